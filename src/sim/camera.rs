//! The simulated D455 as a [`CameraSource`]: each frame is ray-cast from the world at the
//! camera pose the simulator last published (vehicle pose x servo angles), RGB and Z16 depth at
//! the same resolution from the same optical centre (so depth-to-colour is the identity).
//!
//! The [`Shutter`] says when it captures: on the simulator's request with the pose of that
//! instant (lock-step), or at a fixed rate from the newest pose in a [`PoseSlot`] (real time).
//! Frames carry the sim time of their pose as their stamp.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::time::{ClockRef, Stopwatch};

use crossbeam_channel::{Receiver, Sender};

use crate::camera::{CameraError, CameraSource, Frame as CameraFrame, FrameStatus, SourceInfo};
use crate::perception::{CameraModelConfig, ExtrinsicsConfig, PinholeIntrinsics};

use super::render::{CameraPose, Intrinsics, RenderedFrame, Renderer};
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
        *crate::bus::lock(&self.0) = pose;
    }

    pub fn get(&self) -> StampedPose {
        *crate::bus::lock(&self.0)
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
/// One rendered frame with the simulator's ground truth (pose, surface ids) and its cost.
pub struct TruthFrame {
    pub seq: u64,
    pub frame: RenderedFrame,
    pub render_ms: f64,
}

/// When the simulated camera captures.
pub enum Shutter {
    /// One frame per pose sent, blocking until it comes (lock-step: the simulator picks the
    /// instant of every frame). The sender dropped ends the stream.
    OnRequest(Receiver<StampedPose>),
    /// Frames at a fixed period on `clock` from the newest pose (real time).
    Paced {
        pose: PoseSlot,
        period: Duration,
        clock: ClockRef,
    },
}

/// The simulated D455 as a [`CameraSource`]: what the runtime's camera thread reads. Each
/// rendered frame (with its pose and surface ids, the simulator's ground truth) also goes to
/// `truth`, so the simulator can count voxels without reaching into the runtime.
pub struct SimCamera {
    world: Arc<World>,
    renderer: Renderer,
    rendered: RenderedFrame,
    shutter: Shutter,
    next_capture: Option<Instant>,
    truth: Option<Sender<TruthFrame>>,
    info: SourceInfo,
    seq: u64,
}

impl SimCamera {
    pub fn new(
        world: Arc<World>,
        renderer: Renderer,
        shutter: Shutter,
        truth: Option<Sender<TruthFrame>>,
    ) -> Self {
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
            fps: match &shutter {
                Shutter::Paced { period, .. } => Some(1.0 / period.as_secs_f32()),
                Shutter::OnRequest(_) => None,
            },
            model: Some(camera_model(&i)),
        };
        Self {
            rendered: renderer.new_frame(),
            world,
            renderer,
            shutter,
            next_capture: None,
            truth,
            info,
            seq: 0,
        }
    }

    pub fn rendered(&self) -> &RenderedFrame {
        &self.rendered
    }

    /// The pose of the next capture, waiting for it as the shutter says; `None`: no more.
    fn next_pose(&mut self) -> Option<StampedPose> {
        match &self.shutter {
            Shutter::OnRequest(requests) => requests.recv().ok(),
            Shutter::Paced {
                pose,
                period,
                clock,
            } => {
                let due = self.next_capture.unwrap_or_else(|| clock.now());
                clock.sleep_until(due);
                self.next_capture = Some((due + *period).max(clock.now()));
                Some(pose.get())
            }
        }
    }
}

impl CameraSource for SimCamera {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self, into: &mut CameraFrame) -> Result<FrameStatus, CameraError> {
        let Some(pose) = self.next_pose() else {
            return Ok(FrameStatus::EndOfStream);
        };
        self.capture(pose, into)?;
        Ok(FrameStatus::Frame)
    }
}

impl SimCamera {
    /// A camera the simulator triggers itself with [`capture`](Self::capture) (lock-step);
    /// each frame's ground truth goes to `tx`.
    pub fn direct(world: Arc<World>, renderer: Renderer, tx: Option<Sender<TruthFrame>>) -> Self {
        Self::new(
            world,
            renderer,
            Shutter::OnRequest(crossbeam_channel::never()),
            tx,
        )
    }

    /// Renders one frame at `pose` into `out`, stamped with the pose's time.
    pub fn capture(&mut self, pose: StampedPose, out: &mut CameraFrame) -> Result<(), CameraError> {
        let StampedPose { pose, stamp_ns } = pose;
        let watch = Stopwatch::start();
        self.renderer
            .render_into(&self.world, &pose, &mut self.rendered)
            .map_err(|e| CameraError::Unsupported(format!("simulated camera: {e}")))?;
        let render_ms = watch.elapsed_ms();
        let (w, h) = (self.info.colour_width, self.info.colour_height);
        out.resize_colour(w, h);
        out.resize_depth(w, h);
        out.rgb_mut().copy_from_slice(&self.rendered.rgb);
        out.depth_mm_mut().copy_from_slice(&self.rendered.depth_mm);
        out.seq = self.seq;
        out.stamp_ns = stamp_ns;
        if let Some(truth) = &self.truth {
            // The simulator may have stopped listening; the camera goes on either way.
            let _ = truth.send(TruthFrame {
                seq: self.seq,
                frame: self.rendered.clone(),
                render_ms,
            });
        }
        self.seq += 1;
        Ok(())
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
        let (requests, shutter) = crossbeam_channel::unbounded();
        let (truth_tx, truth) = crossbeam_channel::unbounded();
        let mut camera = SimCamera::new(
            world.clone(),
            renderer,
            Shutter::OnRequest(shutter),
            Some(truth_tx),
        );
        requests
            .send(StampedPose {
                pose: ahead,
                stamp_ns: 5,
            })
            .unwrap();
        let mut frame = CameraFrame::default();
        camera.next_frame(&mut frame).unwrap();
        assert_eq!(frame.colour_size(), (64, 36));
        assert_eq!(frame.depth_size(), (64, 36));
        assert_eq!(frame.stamp_ns, 5);
        assert!(frame.depth_mm().iter().any(|&d| d > 0), "sees something");
        let first = frame.depth_mm().to_vec();

        let mut turned = ahead;
        turned.yaw += std::f64::consts::FRAC_PI_2;
        requests
            .send(StampedPose {
                pose: turned,
                stamp_ns: 9,
            })
            .unwrap();
        camera.next_frame(&mut frame).unwrap();
        assert_eq!((frame.seq, frame.stamp_ns), (1, 9));
        assert_ne!(frame.depth_mm(), &first[..], "a new pose gives a new view");
        assert_eq!(camera.rendered().pose, turned);
        let last = truth.try_iter().last().unwrap();
        assert_eq!((last.seq, last.frame.pose), (1, turned));

        drop(requests);
        assert_eq!(
            camera.next_frame(&mut frame).unwrap(),
            FrameStatus::EndOfStream
        );
    }
}
