//! The policy's observation and the builder that assembles it from one depth frame, one
//! heatmap and the latest telemetry and servo feedback, into buffers allocated once.

use nalgebra::{Isometry3, Translation3, Vector3};

use crate::bus::{ConfigIssues, Validate};
use crate::perception::frames::vehicle_to_local_ned;
use crate::perception::{
    BodyTilt, CameraAngles, DepthFrame, DepthImageRef, DepthProcessor, HeatmapRef,
    HeatmapRegistrar, MountConfig, ObstacleMemory, OccupancyBuilder, OccupancyGrid,
    PerceptionConfig, PerceptionError, PinholeIntrinsics, VoxelMap,
};

/// The vehicle's state from telemetry, in LOCAL_NED (north, east, down; metres, m/s, radians).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotState {
    pub position_ned_m: Vector3<f32>,
    pub velocity_ned_m_s: Vector3<f32>,
    pub yaw_rad: f32,
    /// Roll and pitch, used only to level the occupancy grid; the policy acts in the yaw-only frame.
    pub tilt: BodyTilt,
}

/// Everything a policy sees at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Depth at the observation resolution (96x54 by default): metres, normalised, returns.
    pub depth: DepthFrame,
    /// The GazeLNN fixation heatmap registered to the depth frame, same size and layout as `depth`.
    pub heatmap: Vec<f32>,
    /// Ego-centric occupancy in the yaw-only vehicle frame: this frame's obstacles and, with
    /// the map on, every obstacle the map holds.
    pub occupancy: OccupancyGrid,
    /// How much of each occupancy cell the map has seen ([`VoxelMap::cut_explored`]), laid out
    /// as the grid; all 0 without the map.
    pub explored: Vec<f32>,
    /// What the camera has seen so far (`[perception.map] enabled`), this frame included.
    pub map: Option<VoxelMap>,
    /// Depth camera optical frame -> yaw-only vehicle frame at this frame's servo angles
    /// and tilt (the body origin at the vehicle's position).
    pub camera_to_vehicle: Isometry3<f32>,
    pub state: RobotState,
    /// Goal position in LOCAL_NED, metres.
    pub goal_ned_m: Vector3<f32>,
    /// Camera orientation from the servo feedback (pitch up, yaw right, relative to the body).
    pub camera: CameraAngles,
    /// The depth camera's intrinsics at the observation resolution (to turn cells into angles).
    pub intrinsics: PinholeIntrinsics,
}

impl Observation {
    /// The goal relative to the vehicle in the yaw-only vehicle frame (x forward, y right, z down).
    pub fn goal_in_vehicle_frame(&self) -> Vector3<f32> {
        vehicle_to_local_ned(self.state.yaw_rad).inverse()
            * (self.goal_ned_m - self.state.position_ned_m)
    }

    /// Vehicle frame (yaw-only, body origin) -> LOCAL_NED.
    pub fn vehicle_to_world(&self) -> Isometry3<f32> {
        Isometry3::from_parts(
            Translation3::from(self.state.position_ned_m),
            vehicle_to_local_ned(self.state.yaw_rad).into(),
        )
    }
}

/// The inputs of one observation.
#[derive(Debug, Clone, Copy)]
pub struct ObservationInputs<'a> {
    pub depth: DepthImageRef<'a>,
    /// `None` when no heatmap is available: the registered heatmap is then all zeros.
    pub heatmap: Option<HeatmapRef<'a>>,
    pub state: RobotState,
    pub goal_ned_m: Vector3<f32>,
    /// Servo feedback at (or nearest to) the depth frame's timestamp.
    pub camera: CameraAngles,
}

/// Depth processing, heatmap registration and the occupancy grid, run into one reused
/// [`Observation`]; nothing is allocated per frame.
#[derive(Debug, Clone)]
pub struct ObservationBuilder {
    depth: DepthProcessor,
    registrar: HeatmapRegistrar,
    occupancy: OccupancyBuilder,
    memory: ObstacleMemory,
    mount: MountConfig,
    height_band_m: [f32; 2],
    observation: Observation,
}

impl ObservationBuilder {
    pub fn new(config: &PerceptionConfig) -> Result<Self, ConfigIssues> {
        config.validate()?;
        let camera = &config.camera;
        let depth = DepthProcessor::new(config.depth, camera.depth.width, camera.depth.height)
            .map_err(|e| e.within("depth"))?;
        let intrinsics = camera
            .depth
            .scaled_to(config.depth.output_width, config.depth.output_height);
        let registrar = HeatmapRegistrar::new(
            &intrinsics,
            &camera.colour,
            &camera.depth_to_colour.to_isometry(),
        );
        let occupancy = OccupancyBuilder::new(config.occupancy, config.mount, &intrinsics)
            .map_err(|e| e.within("occupancy"))?;
        let map = match config.map.enabled {
            true => Some(VoxelMap::new(config.map, &intrinsics).map_err(|e| e.within("map"))?),
            false => None,
        };
        let frame = depth.new_frame();
        let grid = occupancy.new_grid();
        let observation = Observation {
            heatmap: vec![0.0; frame.metres.len()],
            depth: frame,
            explored: vec![0.0; grid.hits().len()],
            occupancy: grid,
            map,
            camera_to_vehicle: config
                .mount
                .camera_to_vehicle(CameraAngles::CENTRED, BodyTilt::default()),
            state: RobotState::default(),
            goal_ned_m: Vector3::zeros(),
            camera: CameraAngles::CENTRED,
            intrinsics,
        };
        Ok(Self {
            depth,
            registrar,
            occupancy,
            memory: ObstacleMemory::new(config.occupancy.memory_frames),
            mount: config.mount,
            height_band_m: config.occupancy.height_band_m,
            observation,
        })
    }

    /// Builds the observation for one step. On error the previous observation is partly
    /// overwritten and must not be used.
    pub fn build(&mut self, inputs: ObservationInputs) -> Result<&Observation, PerceptionError> {
        let obs = &mut self.observation;
        self.depth.process(inputs.depth, &mut obs.depth)?;
        match inputs.heatmap {
            Some(heatmap) => self
                .registrar
                .register(&obs.depth, heatmap, &mut obs.heatmap)?,
            None => obs.heatmap.fill(0.0),
        }
        self.occupancy.build(
            &obs.depth,
            inputs.camera,
            inputs.state.tilt,
            &mut obs.occupancy,
        )?;
        let position = inputs.state.position_ned_m;
        self.memory.update(
            &mut obs.occupancy,
            nalgebra::Vector2::new(position.x, position.y),
            inputs.state.yaw_rad,
        );
        obs.state = inputs.state;
        obs.goal_ned_m = inputs.goal_ned_m;
        obs.camera = inputs.camera;
        obs.camera_to_vehicle = self
            .mount
            .camera_to_vehicle(inputs.camera, inputs.state.tilt);
        let camera_to_world = obs.vehicle_to_world() * obs.camera_to_vehicle;
        if let Some(map) = obs.map.as_mut() {
            map.integrate(&obs.depth, &camera_to_world)?;
            map.cut_occupancy(
                &position,
                inputs.state.yaw_rad,
                self.height_band_m,
                &mut obs.occupancy,
            );
            map.cut_explored(
                &position,
                inputs.state.yaw_rad,
                self.height_band_m,
                &obs.occupancy,
                &mut obs.explored,
            );
        }
        Ok(&self.observation)
    }

    /// Forgets the map (a new flight or episode), centred on `position_ned_m`.
    pub fn reset_map(&mut self, position_ned_m: &Vector3<f32>) {
        if let Some(map) = self.observation.map.as_mut() {
            map.clear(position_ned_m);
        }
    }

    /// The last observation built.
    pub fn observation(&self) -> &Observation {
        &self.observation
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    #[test]
    fn builds_every_part_from_a_wall_frame() {
        let config = PerceptionConfig::default();
        let mut builder = ObservationBuilder::new(&config).unwrap();
        let (w, h) = (config.camera.depth.width, config.camera.depth.height);
        let depth = vec![3000u16; (w * h) as usize];
        // A heatmap blob at the centre of the colour image.
        let heat: Vec<f32> = (0..54)
            .flat_map(|v| (0..96).map(move |u| (u, v)))
            .map(|(u, v): (i32, i32)| {
                if (u - 48).abs() < 3 && (v - 27).abs() < 3 {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        let state = RobotState {
            yaw_rad: FRAC_PI_2,
            ..RobotState::default()
        };
        let obs = builder
            .build(ObservationInputs {
                depth: DepthImageRef::new(w, h, &depth).unwrap(),
                heatmap: Some(HeatmapRef::new(96, 54, &heat).unwrap()),
                state,
                goal_ned_m: Vector3::new(0.0, 5.0, 0.0),
                camera: CameraAngles::CENTRED,
            })
            .unwrap();
        assert!(obs.depth.metres.iter().all(|&m| (m - 3.0).abs() < 1e-6));
        // (3 - 0.4) / (8 - 0.4)
        assert!((obs.depth.normalised[0] - 2.6 / 7.6).abs() < 1e-6);
        // The colour camera is offset, so the blob moves, but it stays near the centre.
        let hot: Vec<usize> = (0..obs.heatmap.len())
            .filter(|&i| obs.heatmap[i] > 0.5)
            .collect();
        assert!(!hot.is_empty());
        assert!(
            hot.iter()
                .all(|&i| (i % 96).abs_diff(48) < 6 && (i / 96).abs_diff(27) < 5),
            "{hot:?}"
        );
        // The wall is 3 m ahead of the camera, which is 15 cm ahead of the body origin.
        let nearest = obs.occupancy.nearest_obstacle().unwrap();
        assert!((nearest.position_m.x - 3.15).abs() <= 0.125, "{nearest:?}");
        // Facing east with the goal 5 m east: the goal is straight ahead.
        let goal = obs.goal_in_vehicle_frame();
        assert!((goal - Vector3::new(5.0, 0.0, 0.0)).norm() < 1e-5, "{goal}");
    }

    #[test]
    fn missing_heatmap_gives_zeros_and_bad_frames_are_errors() {
        let config = PerceptionConfig::default();
        let mut builder = ObservationBuilder::new(&config).unwrap();
        let depth = vec![0u16; 848 * 480];
        let inputs = ObservationInputs {
            depth: DepthImageRef::new(848, 480, &depth).unwrap(),
            heatmap: None,
            state: RobotState::default(),
            goal_ned_m: Vector3::zeros(),
            camera: CameraAngles::CENTRED,
        };
        let obs = builder.build(inputs).unwrap();
        assert!(obs.heatmap.iter().all(|&v| v == 0.0));
        assert_eq!(
            obs.occupancy.occupied_cells().count(),
            0,
            "holes are not obstacles"
        );
        let small = vec![0u16; 640 * 480];
        let wrong = ObservationInputs {
            depth: DepthImageRef::new(640, 480, &small).unwrap(),
            ..inputs
        };
        assert!(matches!(
            builder.build(wrong),
            Err(PerceptionError::FrameSize { got_width: 640, .. })
        ));
    }
}
