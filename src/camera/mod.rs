//! Camera sources behind one trait: the D455 over plain V4L2, recorded frames replayed from a
//! directory, and (in `gazepilot sim`) the simulator's renderer.
//!
//! A source writes each capture into a caller-owned [`Frame`] that is reused from one capture to
//! the next, so the steady state allocates nothing. Every frame carries a sequence number (gaps
//! are dropped frames) and a timestamp in nanoseconds on a monotonic [`Clock`] that the caller
//! injects: wall time in flight, a manual clock in lock-step simulation and replay, so that a
//! replay gives the same results on any machine.
//!
//! - [`v4l2`]: colour YUYV and depth Z16 from two `/dev/videoN` nodes, decoded by pure functions;
//! - [`replay`](mod@replay): the directory layout [`record`](fn@record) writes (documented in
//!   [`replay`](mod@replay));
//! - [`record`](mod@record): writes any source's frames to such a directory;
//! - [`synthetic`]: a deterministic test pattern, for tests and fixtures;
//! - [`config`]: the `[camera]` config table and [`open_source`].

pub mod config;
pub mod record;
pub mod replay;
pub mod synthetic;
pub mod v4l2;

use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::perception::{CameraModelConfig, DepthImageRef, PerceptionError};

pub use config::{open_source, CameraConfig, Pacing, ReplayConfig, SourceKind, V4l2Config};
pub use record::{record, RecordProgress, RecordSummary, Recorder};
pub use replay::{ReplayOptions, ReplaySource};
pub use synthetic::SyntheticSource;
pub use v4l2::V4l2Source;

/// One capture: an RGB8 colour image and a Z16 depth image (each with its own size), taken at
/// the same moment.
///
/// Buffers are row-major, top row first. Resizing keeps the allocations when the size does not
/// change, so a frame reused by a source allocates only on its first capture.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Frame {
    /// Increases by one per frame the source produced; a gap means frames were dropped.
    pub seq: u64,
    /// Capture time in nanoseconds on the source's monotonic clock (see [`Clock`]).
    pub stamp_ns: u64,
    colour_width: u32,
    colour_height: u32,
    rgb: Vec<u8>,
    depth_width: u32,
    depth_height: u32,
    depth_mm: Vec<u16>,
}

impl Frame {
    /// A black frame with zero depth (no measurement) of the given sizes.
    pub fn new(colour_width: u32, colour_height: u32, depth_width: u32, depth_height: u32) -> Self {
        let mut frame = Self::default();
        frame.resize_colour(colour_width, colour_height);
        frame.resize_depth(depth_width, depth_height);
        frame
    }

    pub fn colour_size(&self) -> (u32, u32) {
        (self.colour_width, self.colour_height)
    }

    pub fn depth_size(&self) -> (u32, u32) {
        (self.depth_width, self.depth_height)
    }

    /// RGB8, 3 bytes a pixel, `colour_width * colour_height * 3` bytes.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    pub fn rgb_mut(&mut self) -> &mut [u8] {
        &mut self.rgb
    }

    /// Depth in millimetres, 0 = no measurement, `depth_width * depth_height` values.
    pub fn depth_mm(&self) -> &[u16] {
        &self.depth_mm
    }

    pub fn depth_mm_mut(&mut self) -> &mut [u16] {
        &mut self.depth_mm
    }

    /// Sets the colour size; keeps the buffer (and its contents) when the size is unchanged.
    pub fn resize_colour(&mut self, width: u32, height: u32) {
        self.colour_width = width;
        self.colour_height = height;
        self.rgb.resize(pixel_count(width, height) * 3, 0);
    }

    /// Sets the depth size; keeps the buffer (and its contents) when the size is unchanged.
    pub fn resize_depth(&mut self, width: u32, height: u32) {
        self.depth_width = width;
        self.depth_height = height;
        self.depth_mm.resize(pixel_count(width, height), 0);
    }

    /// The depth image in the form the perception stages take.
    pub fn depth_image(&self) -> Result<DepthImageRef<'_>, PerceptionError> {
        DepthImageRef::new(self.depth_width, self.depth_height, &self.depth_mm)
    }

    /// A copy of the colour image (allocates: for saving and drawing, not the hot path).
    pub fn to_rgb_image(&self) -> image::RgbImage {
        image::RgbImage::from_raw(self.colour_width, self.colour_height, self.rgb.clone())
            .unwrap_or_default()
    }
}

fn pixel_count(width: u32, height: u32) -> usize {
    width as usize * height as usize
}

/// What [`CameraSource::next_frame`] produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameStatus {
    /// The frame was overwritten with a new capture.
    Frame,
    /// The source has no more frames (a replay without looping); the frame is unchanged.
    EndOfStream,
}

/// Static facts about a source, written into a recording's `camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceInfo {
    /// Human-readable origin, e.g. `v4l2 /dev/video4 + /dev/video2` or `replay DIR`.
    pub description: String,
    pub colour_width: u32,
    pub colour_height: u32,
    pub depth_width: u32,
    pub depth_height: u32,
    /// Nominal frame rate, when the source has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f32>,
    /// Intrinsics and depth-to-colour extrinsics at the streams' resolutions, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<CameraModelConfig>,
}

/// A producer of frames. Implementations write into `into`, reusing its buffers.
pub trait CameraSource: Send {
    fn info(&self) -> &SourceInfo;

    /// Blocks until the next frame is available (or, for a paced replay, due) and writes it into
    /// `into`. Errors name the device or file and what was expected.
    fn next_frame(&mut self, into: &mut Frame) -> Result<FrameStatus, CameraError>;
}

pub use crate::time::{Clock, ManualClock, MonotonicClock};

/// Everything that can go wrong with a camera source, naming the device or file involved.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error("cannot open camera device {}: {source} (expected a V4L2 capture node such as /dev/video0; `v4l2-ctl --list-devices` lists them)", device.display())]
    OpenDevice {
        device: PathBuf,
        source: std::io::Error,
    },
    #[error("camera device {}: {message}", device.display())]
    Device { device: PathBuf, message: String },
    #[error("camera device {}: {action} failed: {source}", device.display())]
    DeviceIo {
        device: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },
    #[error("camera device {}: no frame within {} ms (expected one every {expected_interval_ms} ms); is the stream running?", device.display(), waited.as_millis())]
    Timeout {
        device: PathBuf,
        waited: Duration,
        expected_interval_ms: u64,
    },
    #[error("replay directory {}: {source} (expected a directory written by `gazepilot record`, holding camera.json and frames.jsonl)", dir.display())]
    ReplayDir {
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Metadata { path: PathBuf, message: String },
    #[error("{} line {line}: {message}", path.display())]
    Index {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("frame file {}: {message}", path.display())]
    FrameFile { path: PathBuf, message: String },
    #[error("{what} {}: size {}x{}, expected {}x{}", path.display(), got.0, got.1, expected.0, expected.1)]
    FrameSize {
        what: &'static str,
        path: PathBuf,
        got: (u32, u32),
        expected: (u32, u32),
    },
    #[error("recording to {}: {message}", path.display())]
    Record { path: PathBuf, message: String },
    #[error("camera config: {0}")]
    Config(#[from] crate::bus::ConfigIssues),
    #[error("{0}")]
    Unsupported(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resizing_to_the_same_size_keeps_the_allocation_and_contents() {
        let mut frame = Frame::new(4, 2, 3, 2);
        assert_eq!(frame.rgb().len(), 24);
        assert_eq!(frame.depth_mm().len(), 6);
        frame.rgb_mut()[5] = 7;
        frame.depth_mm_mut()[2] = 1234;
        let (rgb_ptr, depth_ptr) = (frame.rgb().as_ptr(), frame.depth_mm().as_ptr());
        frame.resize_colour(4, 2);
        frame.resize_depth(3, 2);
        assert_eq!(frame.rgb().as_ptr(), rgb_ptr);
        assert_eq!(frame.depth_mm().as_ptr(), depth_ptr);
        assert_eq!(frame.rgb()[5], 7);
        assert_eq!(frame.depth_mm()[2], 1234);
    }

    #[test]
    fn colour_and_depth_sizes_are_independent() {
        let mut frame = Frame::new(6, 4, 3, 2);
        frame.resize_depth(5, 5);
        assert_eq!(frame.colour_size(), (6, 4));
        assert_eq!(frame.depth_size(), (5, 5));
        assert_eq!(frame.rgb().len(), 72);
        let depth = frame.depth_image().unwrap();
        assert_eq!(
            (depth.width(), depth.height(), depth.data().len()),
            (5, 5, 25)
        );
    }
}
