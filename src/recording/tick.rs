//! One core tick as recorded: every input it read (frames by reference) and what it decided.
//!
//! Frames and heatmaps are large, so a tick names them (`seq`, arrival time) and the frames
//! themselves go out once, on the camera topics, when the core steps on them. Instants are
//! written as nanoseconds on the recording clock ([`crate::time::stamp`]).

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::bus::Stamped;
use crate::camera::Frame;
use crate::flight::{FlightHealth, Telemetry};
use crate::gimbal::GimbalFeedback;
use crate::tick::{Command, Core, TickInputs, TickOutputs};

use super::writer::{Entry, Recorder};

/// A frame named by its sequence number and when it arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameRef {
    pub seq: u64,
    #[serde(with = "crate::time::stamp")]
    pub at: Instant,
}

/// The attention output a tick saw: the frame GazeLNN ran on and when it published.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AttentionRef {
    pub frame: FrameRef,
    #[serde(with = "crate::time::stamp")]
    pub at: Instant,
}

/// [`TickInputs`] with the frames named instead of held.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedInputs {
    pub frame: Option<FrameRef>,
    pub attention: Option<AttentionRef>,
    pub telemetry: Option<Telemetry>,
    pub flight: Option<FlightHealth>,
    pub servo: Option<Stamped<GimbalFeedback>>,
    pub waypoint: Option<Vector3<f32>>,
    pub thread_failed: bool,
}

/// The part of [`TickOutputs`] that replay must reproduce (timings are wall-clock, so no).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedOutputs {
    pub holding: bool,
    pub reasons: u32,
    pub command: Option<Command>,
    pub policy_step: bool,
    pub held_step: bool,
    pub rejected: Option<String>,
}

impl From<&TickOutputs> for RecordedOutputs {
    fn from(out: &TickOutputs) -> Self {
        Self {
            holding: out.holding,
            reasons: out.reasons,
            command: out.command,
            policy_step: out.policy_step,
            held_step: out.held_step,
            rejected: out.rejected.clone(),
        }
    }
}

/// One tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    #[serde(with = "crate::time::stamp")]
    pub now: Instant,
    pub inputs: RecordedInputs,
    pub outputs: RecordedOutputs,
}

impl RecordedInputs {
    pub fn of(inputs: &TickInputs) -> Self {
        let frame_ref = |f: &crate::tick::FrameInput| FrameRef {
            seq: f.frame.seq,
            at: f.at,
        };
        Self {
            frame: inputs.frame.as_ref().map(frame_ref),
            attention: inputs.attention.as_ref().map(|a| AttentionRef {
                frame: frame_ref(&a.frame),
                at: a.at,
            }),
            telemetry: inputs.telemetry.copied(),
            flight: inputs.flight,
            servo: inputs.servo.copied(),
            waypoint: inputs.waypoint,
            thread_failed: inputs.thread_failed,
        }
    }
}

/// More than the frames one attention output can lag the newest by.
const SENT_FRAMES: usize = 8;

/// What an executor calls after each tick: sends the tick, and once each the frames and the
/// attention output a policy step used. Never blocks.
pub struct TickRecorder {
    recorder: Recorder,
    /// Arrival stamps of the frames sent lately: GazeLNN's frame can be older than the newest.
    sent_frames: VecDeque<Instant>,
    last_attention_at: Option<Instant>,
}

impl TickRecorder {
    pub fn new(recorder: Recorder) -> Self {
        Self {
            recorder,
            sent_frames: VecDeque::with_capacity(SENT_FRAMES),
            last_attention_at: None,
        }
    }

    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }

    /// After `core` ticked on `inputs` at `now` and decided `out`.
    pub fn record(&mut self, core: &Core, inputs: &TickInputs, out: &TickOutputs, now: Instant) {
        if out.policy_step {
            if let Some(attention) = &inputs.attention {
                if self.last_attention_at != Some(attention.at) {
                    self.last_attention_at = Some(attention.at);
                    self.frame(attention.frame.frame, attention.frame.at);
                    self.recorder.send(Entry::Attention {
                        at: attention.at,
                        frame_at: attention.frame.at,
                        fixations: attention.fixations.to_vec(),
                        heatmap: attention.heatmap.to_vec(),
                    });
                }
            }
            if let Some(frame) = &inputs.frame {
                self.frame(frame.frame, frame.at);
            }
        }
        if out.timing.is_some() {
            // The step built an observation: its grid is the one the policy saw.
            let grid = &core.observation().occupancy;
            let points = grid.occupied_cells().map(|c| [c.x, c.y]).collect();
            self.recorder.send(Entry::Occupancy { at: now, points });
        }
        for event in core.events() {
            self.recorder.send(Entry::Failsafe(now, event.clone()));
        }
        self.recorder.send(Entry::Tick(Box::new(TickRecord {
            now,
            inputs: RecordedInputs::of(inputs),
            outputs: out.into(),
        })));
    }

    fn frame(&mut self, frame: &Arc<Frame>, at: Instant) {
        if !self.sent_frames.contains(&at) {
            if self.sent_frames.len() == SENT_FRAMES {
                self.sent_frames.pop_front();
            }
            self.sent_frames.push_back(at);
            self.recorder.send(Entry::Frame(Arc::clone(frame), at));
        }
    }
}
