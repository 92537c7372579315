//! The simulated D455 as a [`CameraSource`]: each frame is ray-cast from the world at the
//! camera pose the simulator last published (vehicle pose x servo angles), RGB and Z16 depth at
//! the same resolution from the same optical centre (so depth-to-colour is the identity).
//!
//! The pose is shared through a [`PoseSlot`], which the simulator updates every step; frames
//! carry the sim time of that pose as their stamp, so a lock-step run stamps in sim time.

use std::sync::{Arc, Mutex};

use crate::camera::{CameraError, CameraSource, Frame as CameraFrame, FrameStatus, SourceInfo};
use crate::perception::{CameraModelConfig, ExtrinsicsConfig, PinholeIntrinsics};

use super::render::{CameraPose, Frame as RenderedFrame, Intrinsics, Renderer};
use super::world::World;

/// A camera pose and the sim time it holds for, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    pub pose: CameraPose,
    pub stamp_ns: u64,
}

/// The latest camera pose, written by the simulator and read by the camera.
#[derive(Debug, Clone)]
pub struct PoseSlot(Arc<Mutex<StampedPose>>);

impl PoseSlot {
    pub fn new(initial: StampedPose) -> Self {
        Self(Arc::new(Mutex::new(initial)))
    }

    pub fn set(&self, pose: StampedPose) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = pose;
    }

    pub fn get(&self) -> StampedPose {
        *self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The renderer's intrinsics in the perception module's convention (pixel centres at
/// integers, where the renderer puts them at +0.5).
pub fn pinhole(intrinsics: &Intrinsics) -> PinholeIntrinsics {
    PinholeIntrinsics {
        width: intrinsics.width,
        height: intrinsics.height,
        fx: intrinsics.fx as f32,
        fy: intrinsics.fy as f32,
        cx: (intrinsics.cx - 0.5) as f32,
        cy: (intrinsics.cy - 0.5) as f32,
    }
}

/// The camera model the runtime should be configured with for this camera.
pub fn camera_model(intrinsics: &Intrinsics) -> CameraModelConfig {
    let p = pinhole(intrinsics);
    CameraModelConfig {
        depth: p,
        colour: p,
        depth_to_colour: ExtrinsicsConfig::IDENTITY,
    }
}

/// Renders frames of `world` at the pose in a [`PoseSlot`].
pub struct SimCamera {
    world: Arc<World>,
    renderer: Renderer,
    rendered: RenderedFrame,
    pose: PoseSlot,
    info: SourceInfo,
    seq: u64,
}

impl SimCamera {
    pub fn new(world: Arc<World>, renderer: Renderer, pose: PoseSlot) -> Self {
        let i = renderer.intrinsics;
        let info = SourceInfo {
            description: format!(
                "simulated D455 {}x{} in world {}",
                i.width, i.height, world.name
            ),
            colour_width: i.width,
            colour_height: i.height,
            depth_width: i.width,
            depth_height: i.height,
            fps: None,
            model: Some(camera_model(&i)),
        };
        Self {
            rendered: renderer.new_frame(),
            world,
            renderer,
            pose,
            info,
            seq: 0,
        }
    }

    /// The last rendered frame with its pose and surface ids (for voxel statistics).
    pub fn rendered(&self) -> &RenderedFrame {
        &self.rendered
    }

    pub fn pose_slot(&self) -> &PoseSlot {
        &self.pose
    }
}

impl CameraSource for SimCamera {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self, into: &mut CameraFrame) -> Result<FrameStatus, CameraError> {
        let StampedPose { pose, stamp_ns } = self.pose.get();
        self.renderer
            .render_into(&self.world, &pose, &mut self.rendered)
            .map_err(|e| CameraError::Unsupported(format!("simulated camera: {e}")))?;
        let (w, h) = (self.info.colour_width, self.info.colour_height);
        into.resize_colour(w, h);
        into.resize_depth(w, h);
        into.rgb_mut().copy_from_slice(&self.rendered.rgb);
        into.depth_mm_mut().copy_from_slice(&self.rendered.depth_mm);
        into.seq = self.seq;
        into.stamp_ns = stamp_ns;
        self.seq += 1;
        Ok(FrameStatus::Frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::render::{GimbalMount, RenderSettings};

    #[test]
    fn renders_at_the_published_pose_and_stamps_with_its_time() {
        let world = Arc::new(World::generate("corridor", 1).unwrap());
        let renderer = Renderer::new(Intrinsics::d455(64, 36).unwrap(), RenderSettings::default());
        let ahead = CameraPose::on_gimbal(
            world.start,
            world.start_yaw,
            0.0,
            0.0,
            &GimbalMount::default(),
        );
        let slot = PoseSlot::new(StampedPose {
            pose: ahead,
            stamp_ns: 5,
        });
        let mut camera = SimCamera::new(world.clone(), renderer, slot.clone());
        let mut frame = CameraFrame::default();
        camera.next_frame(&mut frame).unwrap();
        assert_eq!(frame.colour_size(), (64, 36));
        assert_eq!(frame.depth_size(), (64, 36));
        assert_eq!(frame.stamp_ns, 5);
        assert!(frame.depth_mm().iter().any(|&d| d > 0), "sees something");
        let first = frame.depth_mm().to_vec();

        let mut turned = ahead;
        turned.yaw += std::f64::consts::FRAC_PI_2;
        slot.set(StampedPose {
            pose: turned,
            stamp_ns: 9,
        });
        camera.next_frame(&mut frame).unwrap();
        assert_eq!((frame.seq, frame.stamp_ns), (1, 9));
        assert_ne!(frame.depth_mm(), &first[..], "a new pose gives a new view");
        assert_eq!(camera.rendered().pose, turned);
    }
}
