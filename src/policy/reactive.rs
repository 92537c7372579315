//! The reactive policy, a [`PotentialField`] navigator and a [`StaticGaze`] or [`ActiveGaze`]
//! controller side by side ([`SplitPolicy`]): the baseline the learned policy must beat and the
//! fallback when it cannot be trusted. Its rules:
//!
//! All in the yaw-only vehicle frame (x forward, y right, z down):
//! - goal seeking: head for the goal at the cruise speed, slowing in proportion near it;
//! - obstacle avoidance, a potential field over the occupancy grid: each occupied cell inside the
//!   influence radius pushes away with a weight growing quadratically from 0 at the influence
//!   radius to 1 at the safety radius. The push is the weighted mean direction times the largest
//!   weight, so a wall of many cells pushes no harder than a pole at the same distance. When the
//!   push opposes the goal (a wall ahead) a tangential term slides along the obstacle, towards
//!   the goal's side or, head-on, the freer side, which breaks the potential field's dead lock;
//! - braking: the speed of approach to the nearest obstacle in the direction of travel is capped,
//!   falling to 0 at the stop distance, so the vehicle never drives into what it sees while it
//!   may still slide along it;
//! - yaw toward the goal (with the map and `max_heading_offset_deg`, up to that far off it when
//!   the exploring gaze wants to look beyond the gimbal's reach); the camera at the heatmap's
//!   weighted centre (active) or forward (static).
//!   The active camera keeps an inhibition of return in the world frame, as human gaze does:
//!   heatmap cells whose world direction lies near one of the last aims are discounted, so the
//!   camera moves on to salient regions it has not looked at instead of tracking one object.
//!   When what is salient has been looked at already, or lies beyond the gimbal's reach, the
//!   camera makes an exploratory saccade to the level direction in its range it has looked at
//!   least recently. Without it GazeLNN's lean toward one side of the image walks the camera
//!   to that side's limit, where it stays.

use serde::{Deserialize, Serialize};

use super::action::{Action, ActionLimits};
use super::gaze::{ActiveGaze, GazeController, StaticGaze};
use super::navigator::{Navigator, PotentialField};
use super::observation::Observation;
use super::Policy;
use crate::bus::{Checker, ConfigIssues, Validate};

/// Where the camera looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum CameraMode {
    /// Forward-facing, pitch = yaw = 0: the paper's baseline.
    Static,
    /// Aimed at where GazeLNN predicts a human would look.
    Active,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReactiveConfig {
    /// Horizontal speed far from the goal and from obstacles.
    pub cruise_speed_m_s: f32,
    /// Horizontal speed near the goal is `goal_gain_per_s * distance` (up to the cruise speed).
    pub goal_gain_per_s: f32,
    /// Within this 3-D distance of the goal the policy holds.
    pub arrival_radius_m: f32,
    pub vertical_gain_per_s: f32,
    pub max_vertical_speed_m_s: f32,
    /// Obstacles farther than this do not push.
    pub influence_radius_m: f32,
    /// Obstacles at or inside this distance push with full weight.
    pub safety_radius_m: f32,
    /// Obstacles farther than this from the line toward the goal are beside the path (a door's
    /// jambs, a corridor's walls): they push only sideways, centring the vehicle, and never
    /// back. Without it a door narrower than twice the influence radius repels the vehicle.
    pub passage_half_width_m: f32,
    /// Repulsion at full weight, as a multiple of the cruise speed.
    pub repulsion_gain: f32,
    /// Sliding along an obstacle at full weight, as a multiple of the cruise speed.
    pub tangential_gain: f32,
    /// Approach speed falls linearly from the cruise speed at `slow_down_distance_m` to 0 at `stop_distance_m`,
    /// measured to the nearest obstacle within `braking_half_angle_deg` of the direction of travel.
    pub slow_down_distance_m: f32,
    pub stop_distance_m: f32,
    pub braking_half_angle_deg: f32,
    /// Yaw rate per radian of bearing error to the goal.
    pub yaw_gain_per_s: f32,
    /// Heatmap cells below this fraction of the peak do not pull the camera (keeps it on the
    /// strongest region rather than on the mean of diffuse mass).
    pub heatmap_peak_fraction: f32,
    /// Angular radius (Gaussian sigma) around each recent aim within which heatmap cells are
    /// discounted; 0 turns the inhibition of return off.
    pub inhibition_of_return_deg: f32,
    /// How many recent aims (policy steps) the inhibition of return remembers.
    pub inhibition_memory_steps: u32,
    /// Explore when less than this share of the heatmap's salience survives the inhibition of
    /// return, or when the salient region is out of the gimbal's reach and the nearest reachable
    /// aim is as little novel; 0 turns exploration off.
    pub explore_below_novelty: f32,
    /// The exploring gaze (with `[perception.map]` on): each step every candidate aim in the
    /// gimbal's range is scored `exploration_gain * g + fixation_attraction * a - turn_cost * t`,
    /// g the share of unknown voxels its view would add (gbplanner's volumetric gain), a the
    /// pull of GazeLNN's not yet attended salient region (1 on it), t the turn in radians; 0
    /// for `exploration_gain` keeps the saliency-only gaze above.
    pub exploration_gain: f32,
    pub fixation_attraction: f32,
    pub turn_cost: f32,
    /// When more than this share of the voxels on the way ahead (to `slow_down_distance_m`)
    /// is unknown, the camera looks where the vehicle goes before anything else.
    pub unknown_ahead_fraction: f32,
    /// The exploring gaze may turn the body this far from facing the goal (degrees) to look
    /// beyond the gimbal's yaw range; the vehicle flies the same path, sideways. 0: the body
    /// always faces the goal.
    pub max_heading_offset_deg: f32,
    /// With the map on, the vehicle heads for the point this far along the cheapest path to
    /// the goal over the map's footprint (unknown space passable) instead of straight at the
    /// goal, so no wall's potential can hold it; 0 flies straight at the goal.
    pub plan_lookahead_m: f32,
    /// The path keeps this far from occupied map cells where it can (it passes closer only
    /// where nothing else leads on, at a steep cost).
    pub plan_clearance_m: f32,
}

impl Default for ReactiveConfig {
    fn default() -> Self {
        Self {
            cruise_speed_m_s: 1.0,
            goal_gain_per_s: 0.5,
            arrival_radius_m: 0.3,
            vertical_gain_per_s: 0.5,
            max_vertical_speed_m_s: 0.5,
            influence_radius_m: 2.5,
            safety_radius_m: 0.6,
            passage_half_width_m: 0.5,
            repulsion_gain: 1.5,
            tangential_gain: 0.8,
            slow_down_distance_m: 3.0,
            stop_distance_m: 0.8,
            braking_half_angle_deg: 30.0,
            yaw_gain_per_s: 1.0,
            heatmap_peak_fraction: 0.5,
            inhibition_of_return_deg: 10.0,
            inhibition_memory_steps: 20,
            explore_below_novelty: 0.3,
            exploration_gain: 1.0,
            fixation_attraction: 0.2,
            turn_cost: 0.03,
            unknown_ahead_fraction: 0.3,
            max_heading_offset_deg: 0.0,
            plan_lookahead_m: 1.5,
            plan_clearance_m: 0.6,
        }
    }
}

impl Validate for ReactiveConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.positive("cruise_speed_m_s", self.cruise_speed_m_s, 20.0);
        check.positive("goal_gain_per_s", self.goal_gain_per_s, 10.0);
        check.positive("arrival_radius_m", self.arrival_radius_m, 10.0);
        check.positive("vertical_gain_per_s", self.vertical_gain_per_s, 10.0);
        check.positive("max_vertical_speed_m_s", self.max_vertical_speed_m_s, 10.0);
        check.positive("safety_radius_m", self.safety_radius_m, 10.0);
        let (safety, stop) = (self.safety_radius_m, self.stop_distance_m);
        check.above(
            "influence_radius_m",
            self.influence_radius_m,
            Some("safety_radius_m"),
            safety,
            20.0,
        );
        check.positive("passage_half_width_m", self.passage_half_width_m, 10.0);
        check.range("repulsion_gain", self.repulsion_gain, 0.0, 10.0);
        check.range("tangential_gain", self.tangential_gain, 0.0, 10.0);
        check.range("stop_distance_m", stop, 0.0, 20.0);
        check.above(
            "slow_down_distance_m",
            self.slow_down_distance_m,
            Some("stop_distance_m"),
            stop,
            50.0,
        );
        check.positive("braking_half_angle_deg", self.braking_half_angle_deg, 90.0);
        check.range("yaw_gain_per_s", self.yaw_gain_per_s, 0.0, 10.0);
        check.range(
            "heatmap_peak_fraction",
            self.heatmap_peak_fraction,
            0.0,
            0.99,
        );
        check.range(
            "inhibition_of_return_deg",
            self.inhibition_of_return_deg,
            0.0,
            90.0,
        );
        check.range(
            "inhibition_memory_steps",
            self.inhibition_memory_steps,
            0,
            600,
        );
        check.range(
            "explore_below_novelty",
            self.explore_below_novelty,
            0.0,
            1.0,
        );
        check.range("exploration_gain", self.exploration_gain, 0.0, 100.0);
        check.range("fixation_attraction", self.fixation_attraction, 0.0, 100.0);
        check.range("turn_cost", self.turn_cost, 0.0, 100.0);
        check.range("plan_lookahead_m", self.plan_lookahead_m, 0.0, 8.0);
        check.range("plan_clearance_m", self.plan_clearance_m, 0.0, 2.0);
        check.range(
            "max_heading_offset_deg",
            self.max_heading_offset_deg,
            0.0,
            135.0,
        );
        check.range(
            "unknown_ahead_fraction",
            self.unknown_ahead_fraction,
            0.0,
            1.0,
        );
    }
}

/// A navigator and a gaze controller side by side: the policy the runtime flies. The reactive
/// parts by default ([`SplitPolicy::reactive`]); a learned navigator or gaze controller replaces
/// either through [`SplitPolicy::new`].
pub struct SplitPolicy {
    navigator: Box<dyn Navigator + Send>,
    gaze: Box<dyn GazeController + Send>,
}

impl SplitPolicy {
    pub fn new(navigator: Box<dyn Navigator + Send>, gaze: Box<dyn GazeController + Send>) -> Self {
        Self { navigator, gaze }
    }

    /// The reactive navigator with the static or active gaze; `limits` bound the camera aim to
    /// the gimbal's range (the shaper clamps the rest).
    pub fn reactive(
        config: ReactiveConfig,
        limits: ActionLimits,
        camera_mode: CameraMode,
    ) -> Result<Self, ConfigIssues> {
        config.validate()?;
        limits.validate_at("limits")?;
        let gaze: Box<dyn GazeController + Send> = match camera_mode {
            CameraMode::Static => Box::new(StaticGaze),
            CameraMode::Active => Box::new(ActiveGaze::new(config, limits)),
        };
        Ok(Self::new(Box::new(PotentialField::new(config)), gaze))
    }
}

impl Policy for SplitPolicy {
    fn reset(&mut self) {
        self.navigator.reset();
        self.gaze.reset();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        // The gaze first: it may ask the body to turn so that it can look where it wants.
        let facing = self.navigator.facing_rad(obs);
        let camera = self.gaze.aim(obs, facing);
        let motion = self.navigator.navigate(obs, self.gaze.heading_offset_rad());
        Action {
            velocity_m_s: motion.velocity_m_s,
            yaw_rate_rad_s: motion.yaw_rate_rad_s,
            camera,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::{BodyTilt, DepthFrame, OccupancyConfig, PinholeIntrinsics};
    use crate::perception::{CameraAngles, OccupancyGrid};
    use crate::policy::observation::RobotState;
    use nalgebra::Vector3;
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_4};

    const CAMERA: PinholeIntrinsics = crate::perception::camera_model::TEST_96X54;

    fn observation(goal_ned: [f32; 3], yaw: f32) -> Observation {
        Observation {
            depth: DepthFrame::new(96, 54, 0.4, 8.0),
            heatmap: vec![0.0; 96 * 54],
            occupancy: OccupancyGrid::new(&OccupancyConfig::default()),
            explored: vec![0.0; 64 * 64],
            state: RobotState {
                yaw_rad: yaw,
                tilt: BodyTilt::default(),
                ..RobotState::default()
            },
            goal_ned_m: Vector3::from(goal_ned),
            camera: CameraAngles::CENTRED,
            intrinsics: CAMERA,
            map: None,
            camera_to_vehicle: nalgebra::Isometry3::identity(),
        }
    }

    /// Marks the cells covering the vehicle-frame segment from `a` to `b` as occupied.
    fn add_wall(obs: &mut Observation, a: [f32; 2], b: [f32; 2]) {
        for step in 0..=200 {
            let t = step as f32 / 200.0;
            let (x, y) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
            for _ in 0..2 {
                obs.occupancy.insert(x, y);
            }
        }
    }

    fn policy(mode: CameraMode) -> SplitPolicy {
        SplitPolicy::reactive(ReactiveConfig::default(), ActionLimits::default(), mode).unwrap()
    }

    #[test]
    fn free_space_flies_at_cruise_speed_toward_the_goal() {
        let action = policy(CameraMode::Static).act(&observation([10.0, 0.0, 0.0], 0.0));
        assert!(
            (action.velocity_m_s - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-6,
            "{action:?}"
        );
        assert_eq!(action.yaw_rate_rad_s, 0.0);
        // Near the goal the speed is proportional to the distance: 0.5 / s * 1 m.
        let action = policy(CameraMode::Static).act(&observation([1.0, 0.0, -2.0], 0.0));
        assert!((action.velocity_m_s.x - 0.5).abs() < 1e-6);
        assert!(
            (action.velocity_m_s.z + 0.5).abs() < 1e-6,
            "climb clamped to 0.5 m/s: {action:?}"
        );
        // At the goal: hold.
        let action = policy(CameraMode::Static).act(&observation([0.1, 0.1, 0.0], 0.0));
        assert_eq!(action.velocity_m_s, Vector3::zeros());
        assert_eq!(action.yaw_rate_rad_s, 0.0);
    }

    #[test]
    fn the_goal_is_taken_in_the_yaw_only_frame() {
        // Facing north, goal due east: fly right and yaw right at gain * 90 degrees.
        let action = policy(CameraMode::Static).act(&observation([0.0, 10.0, 0.0], 0.0));
        assert!(
            (action.velocity_m_s - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-5,
            "{action:?}"
        );
        assert!((action.yaw_rate_rad_s - FRAC_PI_2).abs() < 1e-5);
        // Facing east, the same goal is straight ahead.
        let action = policy(CameraMode::Static).act(&observation([0.0, 10.0, 0.0], FRAC_PI_2));
        assert!(
            (action.velocity_m_s - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-5,
            "{action:?}"
        );
        assert!(action.yaw_rate_rad_s.abs() < 1e-5);
    }

    #[test]
    fn a_wall_in_front_slows_and_turns() {
        let free = policy(CameraMode::Static).act(&observation([10.0, 0.0, 0.0], 0.0));
        let mut walled = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut walled, [1.2, -3.0], [1.2, 3.0]);
        let action = policy(CameraMode::Static).act(&walled);
        assert!(
            action.velocity_m_s.x < 0.2 * free.velocity_m_s.x,
            "forward speed {action:?}"
        );
        assert!(
            action.velocity_m_s.y.abs() > 0.2,
            "slides along the wall: {action:?}"
        );
        // Never toward the wall faster than the braking allows, even right in front of it.
        let mut close = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut close, [0.7, -3.0], [0.7, 3.0]);
        assert!(policy(CameraMode::Static).act(&close).velocity_m_s.x <= 0.0);
    }

    #[test]
    fn an_obstacle_on_the_left_pushes_right() {
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [1.5, -1.5], [1.5, -0.2]);
        let action = policy(CameraMode::Static).act(&obs);
        assert!(action.velocity_m_s.y > 0.1, "{action:?}");
        // Mirrored, it pushes left.
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [1.5, 0.2], [1.5, 1.5]);
        assert!(policy(CameraMode::Static).act(&obs).velocity_m_s.y < -0.1);
    }

    #[test]
    fn head_on_the_passing_side_is_the_freer_one_and_then_sticks() {
        let symmetric = || {
            let mut obs = observation([10.0, 0.0, 0.0], 0.0);
            add_wall(&mut obs, [1.2, -2.0], [1.2, 2.0]);
            obs
        };
        // More wall on the left: pass on the right.
        let mut left_heavy = symmetric();
        add_wall(&mut left_heavy, [0.9, -1.5], [0.9, -0.5]);
        let mut reactive = policy(CameraMode::Static);
        assert!(reactive.act(&left_heavy).velocity_m_s.y > 0.1);
        // More wall on the right: pass on the left.
        let mut right_heavy = symmetric();
        add_wall(&mut right_heavy, [0.9, 0.5], [0.9, 1.5]);
        assert!(reactive.act(&right_heavy).velocity_m_s.y < -0.1);
        // Then a symmetric wall keeps the side last chosen, step after step.
        for _ in 0..5 {
            assert!(reactive.act(&symmetric()).velocity_m_s.y < -0.1);
        }
        // Once the way is clear the choice is forgotten (the right is the default).
        reactive.act(&observation([10.0, 0.0, 0.0], 0.0));
        assert!(reactive.act(&symmetric()).velocity_m_s.y > 0.1);
    }

    #[test]
    fn a_door_on_the_way_is_flown_through_not_pushed_back_from() {
        // A wall 0.6 m ahead with a 1.3 m door on the line to the goal: the jambs are beside
        // the path, so they do not push back (a plain potential field backs off here).
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [0.6, -3.0], [0.6, -0.65]);
        add_wall(&mut obs, [0.6, 0.65], [0.6, 3.0]);
        let through = policy(CameraMode::Static).act(&obs).velocity_m_s;
        assert!(through.x > 0.9, "{through:?}");
        assert!(through.y.abs() < 0.05, "{through:?}");
        // 0.3 m off the door's centre line the near jamb is on the path: the vehicle slows and
        // moves over toward the middle instead of flying into it.
        let mut off_centre = observation([10.0, 0.3, 0.0], 0.0);
        add_wall(&mut off_centre, [0.6, -3.0], [0.6, -0.35]);
        add_wall(&mut off_centre, [0.6, 0.95], [0.6, 3.0]);
        let centring = policy(CameraMode::Static).act(&off_centre).velocity_m_s;
        assert!(centring.x >= 0.0 && centring.x < 0.5, "{centring:?}");
        assert!(centring.y > 0.03, "{centring:?}");
    }

    #[test]
    fn a_jamb_beside_the_vehicle_is_never_approached() {
        // A long wall 1.2 m to the left centres the vehicle rightward (beside the path, it
        // pushes sideways), toward a jamb 0.4 m to its right and level with it: outside the
        // braking cone ahead, inside the safety radius. The vehicle goes on, not into it.
        let mut obs = observation([3.0, 0.5, 0.0], 0.0);
        add_wall(&mut obs, [-2.0, -1.2], [2.0, -1.2]);
        add_wall(&mut obs, [-0.2, 0.4], [0.0, 0.4]);
        let velocity = policy(CameraMode::Static).act(&obs).velocity_m_s;
        assert!(velocity.y <= 1e-6, "toward the jamb: {velocity:?}");
        assert!(velocity.x > 0.3, "stalled: {velocity:?}");
    }

    #[test]
    fn with_a_map_the_contact_guard_keeps_off_what_the_map_holds_out_of_view() {
        use crate::perception::{MapConfig, VoxelMap};
        use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
        // A wall seen earlier by a camera looking north: its face 0.45 m north of the vehicle,
        // which now faces east with the wall on its left and nothing in its grid. The goal is
        // ahead and to the left: the vehicle goes ahead, not into the wall.
        let z = -1.05;
        let mut map = VoxelMap::new(MapConfig::default(), &CAMERA).unwrap();
        let optical_to_ned = Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, 0.0, 1.0, //
            1.0, 0.0, 0.0, //
            0.0, 1.0, 0.0,
        ));
        let pose = Isometry3::from_parts(
            Translation3::new(-2.55, 0.05, z),
            UnitQuaternion::from_rotation_matrix(&optical_to_ned),
        );
        let mut wall = DepthFrame::new(96, 54, 0.4, 8.0);
        wall.metres.fill(3.0);
        wall.hit.fill(true);
        map.integrate(&wall, &pose).unwrap();
        let mut obs = observation([2.0, 3.0, z], FRAC_PI_2);
        obs.state.position_ned_m = Vector3::new(0.0, 0.0, z);
        let blind = policy(CameraMode::Static).act(&obs).velocity_m_s;
        assert!(
            blind.y < -0.1,
            "without the map it heads for the wall: {blind:?}"
        );
        obs.map = Some(map);
        let velocity = policy(CameraMode::Static).act(&obs).velocity_m_s;
        assert!(velocity.y >= -1e-6, "toward the wall: {velocity:?}");
        assert!(velocity.x > 0.5, "stalled: {velocity:?}");
    }

    #[test]
    fn obstacles_behind_do_not_slow_the_vehicle() {
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [-1.5, -3.0], [-1.5, 3.0]);
        let action = policy(CameraMode::Static).act(&obs);
        assert!((action.velocity_m_s.x - 1.0).abs() < 1e-6, "{action:?}");
    }

    /// A heatmap hot on the 2x2 cells around `(u, v)` (cell indices `u, u + 1` and `v, v + 1`).
    fn hot_square(obs: &mut Observation, u: usize, v: usize) {
        for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            obs.heatmap[(v + dv) * 96 + u + du] = 1.0;
        }
    }

    #[test]
    fn active_camera_aims_at_the_heatmap_centre_through_the_intrinsics() {
        // Centre (71.5, 26.5): 24 px right of cx with fx = 48, i.e. atan(0.5) = 26.57 degrees right.
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut obs, 71, 26);
        obs.heatmap[0] = 0.3; // below half the peak: ignored
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!((aim.yaw_rad - 0.5f32.atan()).abs() < 1e-5, "{aim:?}");
        assert!(aim.pitch_rad.abs() < 1e-5);
        // The offset adds to the current pan, and a region above the centre pitches up.
        obs.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: 10f32.to_radians(),
        };
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!(
            (aim.yaw_rad - (0.5f32.atan() + 10f32.to_radians())).abs() < 1e-5,
            "{aim:?}"
        );
        let mut up = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut up, 47, 2);
        assert!(policy(CameraMode::Active).act(&up).camera.pitch_rad > 0.3);
        // Static mode ignores the heatmap.
        assert_eq!(
            policy(CameraMode::Static).act(&obs).camera,
            CameraAngles::CENTRED
        );
    }

    #[test]
    fn the_active_camera_moves_on_from_what_it_just_looked_at() {
        let mut looking = policy(CameraMode::Active);
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut obs, 71, 26);
        let first = looking.act(&obs).camera;
        // With the camera there, that region sits on the optical axis; an equally salient one
        // lies atan(0.5) = 26.6 degrees to its left.
        let mut next = observation([10.0, 0.0, 0.0], 0.0);
        next.camera = first;
        hot_square(&mut next, 47, 26);
        hot_square(&mut next, 23, 26);
        let without_memory = policy(CameraMode::Active).act(&next).camera;
        let moved_on = looking.act(&next).camera;
        let left = first.yaw_rad - 0.5f32.atan();
        assert!(
            (moved_on.yaw_rad - left).abs() < 0.03,
            "{first:?} -> {moved_on:?}"
        );
        // A policy that has not looked yet aims between the two.
        assert!(
            without_memory.yaw_rad > left + 0.15 && without_memory.yaw_rad < first.yaw_rad - 0.15,
            "{without_memory:?}"
        );
        // Reset (a failsafe hold) forgets what was looked at.
        looking.reset();
        assert_eq!(looking.act(&next).camera, without_memory);
    }

    #[test]
    fn once_the_salient_region_has_been_looked_at_the_camera_explores_both_sides() {
        let limit = ActionLimits::default().camera_yaw_limit_deg.to_radians();
        let mut looking = policy(CameraMode::Active);
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut obs, 47, 26); // on the optical axis
        let first = looking.act(&obs).camera;
        assert!(first.yaw_rad.abs() < 1e-5, "{first:?}");
        // The same region again: it has been seen, so the camera turns to a side it has not
        // looked at (both are as far; the tie goes to the first candidate, the left limit)...
        let second = looking.act(&obs).camera;
        assert!((second.yaw_rad + limit).abs() < 1e-5, "{second:?}");
        assert_eq!(second.pitch_rad, 0.0);
        // The saccade is ballistic: half way there, a new salient region does not redirect it.
        let mut on_the_way = observation([10.0, 0.0, 0.0], 0.0);
        on_the_way.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: -limit / 2.0,
        };
        hot_square(&mut on_the_way, 80, 10);
        assert_eq!(looking.act(&on_the_way).camera, second);
        // ...and from there, with the heatmap again on what it now looks at, to the other side.
        obs.camera = second;
        let third = looking.act(&obs).camera;
        assert!((third.yaw_rad - limit).abs() < 1e-5, "{third:?}");
        // With exploration off it keeps tracking the region.
        let mut tracking = SplitPolicy::reactive(
            ReactiveConfig {
                explore_below_novelty: 0.0,
                ..ReactiveConfig::default()
            },
            ActionLimits::default(),
            CameraMode::Active,
        )
        .unwrap();
        let mut centred = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut centred, 47, 26);
        tracking.act(&centred);
        assert!(tracking.act(&centred).camera.yaw_rad.abs() < 1e-5);
    }

    #[test]
    fn a_salient_region_beyond_the_gimbal_limit_sends_the_camera_to_the_other_side() {
        let limit = ActionLimits::default().camera_yaw_limit_deg.to_radians();
        let mut looking = policy(CameraMode::Active);
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        obs.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: -limit,
        };
        hot_square(&mut obs, 2, 26); // 43 degrees further left than the limit
                                     // The first time the limit is an aim it has not looked at: it goes there.
        let first = looking.act(&obs).camera;
        assert!((first.yaw_rad + limit).abs() < 1e-5, "{first:?}");
        // Pinned at the limit it has just looked along, it explores the far side instead.
        let second = looking.act(&obs).camera;
        assert!((second.yaw_rad - limit).abs() < 1e-5, "{second:?}");
    }

    #[test]
    fn camera_aim_respects_the_gimbal_limits_and_holds_without_a_heatmap() {
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        obs.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: 40f32.to_radians(),
        };
        hot_square(&mut obs, 94, 26); // 26 degrees further right: beyond 45
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!((aim.yaw_rad - 45f32.to_radians()).abs() < 1e-6, "{aim:?}");
        let empty = Observation {
            camera: CameraAngles {
                pitch_rad: -0.2,
                yaw_rad: 0.3,
            },
            ..observation([10.0, 0.0, 0.0], 0.0)
        };
        assert_eq!(policy(CameraMode::Active).act(&empty).camera, empty.camera);
        let mut nan = observation([10.0, 0.0, 0.0], 0.0);
        nan.heatmap.fill(f32::NAN);
        assert!(policy(CameraMode::Active)
            .act(&nan)
            .camera
            .yaw_rad
            .is_finite());
    }

    #[test]
    fn config_validation_names_the_key() {
        let bad = ReactiveConfig {
            influence_radius_m: 0.5,
            ..ReactiveConfig::default()
        };
        let err = bad.validate().unwrap_err();
        assert_eq!(err[0].key, "influence_radius_m");
        assert!(err[0].allowed.contains("safety_radius_m = 0.6"));
        assert!(SplitPolicy::reactive(
            ReactiveConfig::default(),
            ActionLimits {
                max_speed_m_s: 0.0,
                ..ActionLimits::default()
            },
            CameraMode::Active
        )
        .is_err());
    }

    /// A map that saw a wall 3 m away in each of `yaws` (world, radians) from 1 m up.
    fn map_seen_towards(yaws: &[f32]) -> crate::perception::VoxelMap {
        use crate::perception::frames::{optical_to_gimbal, vehicle_to_local_ned};
        let mut map =
            crate::perception::VoxelMap::new(crate::perception::MapConfig::default(), &CAMERA)
                .unwrap();
        let mut wall = DepthFrame::new(96, 54, 0.4, 8.0);
        wall.metres.fill(3.0);
        wall.hit.fill(true);
        for &yaw in yaws {
            let rotation = vehicle_to_local_ned(yaw) * optical_to_gimbal();
            let pose = nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(0.0, 0.0, -1.0),
                rotation.into(),
            );
            map.integrate(&wall, &pose).unwrap();
        }
        map
    }

    fn exploring(map: crate::perception::VoxelMap, velocity_ned: [f32; 3]) -> Observation {
        let mut obs = observation([10.0, 0.0, -1.0], 0.0);
        obs.state.position_ned_m = Vector3::new(0.0, 0.0, -1.0);
        obs.state.velocity_ned_m_s = Vector3::from(velocity_ned);
        obs.map = Some(map);
        obs
    }

    #[test]
    fn the_exploring_gaze_turns_to_the_side_the_map_has_not_seen() {
        // Ahead (north) and left (west) seen, right (east) not.
        let obs = exploring(map_seen_towards(&[0.0, -FRAC_PI_2]), [1.0, 0.0, 0.0]);
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!(aim.yaw_rad > 0.5, "{aim:?}");
        // Seen to the right instead: it turns left.
        let obs = exploring(map_seen_towards(&[0.0, FRAC_PI_2]), [1.0, 0.0, 0.0]);
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!(aim.yaw_rad < -0.5, "{aim:?}");
    }

    #[test]
    fn the_exploring_gaze_turns_the_body_to_look_beyond_the_gimbal_s_reach() {
        // Seen: ahead, both sides at 45 degrees and the left; unseen: the right, beyond the
        // gimbal's 45 degrees (a wall 3 m away fills a 90-degree view).
        let seen = [0.0, -FRAC_PI_4, FRAC_PI_4, -FRAC_PI_2];
        let turning = |offset_deg: f32| {
            // Straight at the goal: the walls the map holds would bend a planned course.
            let config = ReactiveConfig {
                max_heading_offset_deg: offset_deg,
                plan_lookahead_m: 0.0,
                ..ReactiveConfig::default()
            };
            let limits = ActionLimits {
                camera_yaw_limit_deg: 45.0,
                ..ActionLimits::default()
            };
            let mut policy = SplitPolicy::reactive(config, limits, CameraMode::Active).unwrap();
            policy.act(&exploring(map_seen_towards(&seen), [1.0, 0.0, 0.0]))
        };
        // Facing the goal (north), the body holds its heading: the gimbal is all it has.
        let facing = turning(0.0);
        assert!(facing.yaw_rate_rad_s.abs() < 1e-6, "{facing:?}");
        // Allowed to turn, the body yaws right with the camera at the right limit.
        let turned = turning(90.0);
        assert!(turned.yaw_rate_rad_s > 0.2, "{turned:?}");
        assert!(
            (turned.camera.yaw_rad - FRAC_PI_4).abs() < 1e-4,
            "{turned:?}"
        );
        // The velocity still points at the goal.
        assert!(turned.velocity_m_s.x > 0.9 && turned.velocity_m_s.y.abs() < 1e-4);
    }

    #[test]
    fn with_the_map_the_vehicle_heads_and_faces_around_a_wall_it_saw_not_into_it() {
        // A wall seen 3 m ahead, 90 degrees wide from 1 m up; the goal 10 m beyond it. The
        // potential field alone would fly at it and brake; the planned course leaves by a side.
        let obs = exploring(map_seen_towards(&[0.0]), [0.0, 0.0, 0.0]);
        for mode in [CameraMode::Static, CameraMode::Active] {
            let action = policy(mode).act(&obs);
            let v = action.velocity_m_s;
            assert!(v.y.abs() > 0.3 * v.x.abs(), "{mode:?}: {action:?}");
            // The body turns the same way it flies.
            assert!(action.yaw_rate_rad_s * v.y > 0.0, "{mode:?}: {action:?}");
        }
        // With no lookahead the course is the goal's: straight on.
        let config = ReactiveConfig {
            plan_lookahead_m: 0.0,
            ..ReactiveConfig::default()
        };
        let mut straight =
            SplitPolicy::reactive(config, ActionLimits::default(), CameraMode::Static).unwrap();
        let action = straight.act(&obs);
        assert!(action.velocity_m_s.y.abs() < 1e-3, "{action:?}");
        assert!(action.yaw_rate_rad_s.abs() < 1e-6, "{action:?}");
    }

    #[test]
    fn the_exploring_gaze_looks_where_the_vehicle_goes_while_the_way_is_unknown() {
        // Nothing seen; flying north-east at 45 degrees: the camera looks that way first.
        let obs = exploring(map_seen_towards(&[]), [0.7, 0.7, 0.0]);
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!(
            (aim.yaw_rad - std::f32::consts::FRAC_PI_4).abs() < 1e-3,
            "{aim:?}"
        );
        assert_eq!(aim.pitch_rad, 0.0);
        // Hovering, the goal's bearing (straight ahead) is the way.
        let hover = exploring(map_seen_towards(&[]), [0.0, 0.0, 0.0]);
        let aim = policy(CameraMode::Active).act(&hover).camera;
        assert!(aim.yaw_rad.abs() < 1e-3, "{aim:?}");
    }

    #[test]
    fn the_exploring_gaze_follows_saliency_where_the_map_is_no_reason_to_turn() {
        // Seen on every side, and the gimbal's pitch kept within what the walls' frames saw
        // (the map has no floor): no volumetric gain anywhere, so GazeLNN's salient region
        // (the image's right edge) decides.
        let yaws = [0.0, FRAC_PI_2, -FRAC_PI_2, std::f32::consts::PI];
        let mut obs = exploring(map_seen_towards(&yaws), [1.0, 0.0, 0.0]);
        for v in 20..34 {
            for u in 80..90 {
                obs.heatmap[v * 96 + u] = 1.0;
            }
        }
        let level = ActionLimits {
            camera_pitch_limit_deg: 10.0,
            ..ActionLimits::default()
        };
        let mut exploring_policy =
            SplitPolicy::reactive(ReactiveConfig::default(), level, CameraMode::Active).unwrap();
        let aim = exploring_policy.act(&obs).camera;
        assert!(aim.yaw_rad > 0.3, "{aim:?}");
        // With exploration off the map changes nothing: the saliency-only gaze aims alike.
        let config = ReactiveConfig {
            exploration_gain: 0.0,
            ..ReactiveConfig::default()
        };
        let mut saliency_only =
            SplitPolicy::reactive(config, ActionLimits::default(), CameraMode::Active).unwrap();
        let mut no_map = obs.clone();
        no_map.map = None;
        assert_eq!(
            saliency_only.act(&obs).camera,
            policy(CameraMode::Active).act(&no_map).camera
        );
    }
}
