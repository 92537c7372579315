//! A deterministic test pattern as a [`CameraSource`]: for tests, benches and fixtures that need
//! frames with known content and no camera.
//!
//! Frame `i`: the colour image is a gradient (red grows left to right, green top to bottom,
//! blue constant 64) with a white disc whose centre moves right by `w / 16` pixels a frame; the
//! depth image is open space at 6000 mm, a wall at 1500 mm over the right quarter, a pole at
//! 2500 mm that moves left by `w / 24` pixels a frame, and a 4x4 hole (0 = no measurement) in
//! the top-left corner. Integer arithmetic only, so every machine renders the same bytes.
//! Stamps are `i` frame periods after `start_ns`; the source does not wait (lock-step).

use super::{CameraError, CameraSource, Frame, FrameStatus, SourceInfo};
use crate::perception::{CameraModelConfig, ExtrinsicsConfig, PinholeIntrinsics};

/// Depth of the open background, mm.
pub const BACKGROUND_MM: u16 = 6000;
/// Depth of the wall over the right quarter, mm.
pub const WALL_MM: u16 = 1500;
/// Depth of the moving pole, mm.
pub const POLE_MM: u16 = 2500;
/// Side of the hole in the top-left corner, pixels.
pub const HOLE_SIDE: u32 = 4;

#[derive(Debug, Clone)]
pub struct SyntheticSource {
    info: SourceInfo,
    period_ns: u64,
    start_ns: u64,
    frames: Option<u64>,
    next: u64,
}

impl SyntheticSource {
    /// A source of `frames` frames (`None`: endless) at `fps`, with D455-like intrinsics scaled
    /// to the two sizes.
    pub fn new(
        (colour_width, colour_height): (u32, u32),
        (depth_width, depth_height): (u32, u32),
        fps: u32,
        frames: Option<u64>,
    ) -> Self {
        let model = CameraModelConfig {
            depth: PinholeIntrinsics::D455_DEPTH_848X480.scaled_to(depth_width, depth_height),
            colour: PinholeIntrinsics::D455_COLOUR_1280X720.scaled_to(colour_width, colour_height),
            depth_to_colour: ExtrinsicsConfig::D455_DEPTH_TO_COLOUR,
        };
        let fps = fps.max(1);
        Self {
            info: SourceInfo {
                description: format!(
                    "synthetic {colour_width}x{colour_height} colour, {depth_width}x{depth_height} depth"
                ),
                colour_width,
                colour_height,
                depth_width,
                depth_height,
                fps: Some(fps as f32),
                model: Some(model),
            },
            period_ns: 1_000_000_000 / u64::from(fps),
            start_ns: 0,
            frames,
            next: 0,
        }
    }

    /// Stamps start at `start_ns` instead of 0.
    pub fn starting_at(mut self, start_ns: u64) -> Self {
        self.start_ns = start_ns;
        self
    }

    /// Frame `index` of the pattern, written into `frame` (resized to this source's sizes).
    pub fn render(&self, index: u64, frame: &mut Frame) {
        let info = &self.info;
        frame.resize_colour(info.colour_width, info.colour_height);
        frame.resize_depth(info.depth_width, info.depth_height);
        render_colour(
            index,
            info.colour_width,
            info.colour_height,
            frame.rgb_mut(),
        );
        render_depth(
            index,
            info.depth_width,
            info.depth_height,
            frame.depth_mm_mut(),
        );
        frame.seq = index;
        frame.stamp_ns = self.start_ns + index * self.period_ns;
    }
}

fn render_colour(index: u64, width: u32, height: u32, rgb: &mut [u8]) {
    let (w, h) = (u64::from(width), u64::from(height));
    let cx = (w / 4 + index * (w / 16).max(1)) % w.max(1);
    let cy = h / 2;
    let radius = (h / 8).max(1);
    for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
        let (x, y) = (i as u64 % w, i as u64 / w);
        let in_disc = x.abs_diff(cx).pow(2) + y.abs_diff(cy).pow(2) <= radius * radius;
        if in_disc {
            px.copy_from_slice(&[255, 255, 255]);
        } else {
            px[0] = (x * 255 / (w - 1).max(1)) as u8;
            px[1] = (y * 255 / (h - 1).max(1)) as u8;
            px[2] = 64;
        }
    }
}

fn render_depth(index: u64, width: u32, height: u32, depth: &mut [u16]) {
    let (w, h) = (u64::from(width), u64::from(height));
    let wall_from = w - w / 4;
    let pole_half = (w / 32).max(1);
    let pole_x = (w / 2 + w - (index * (w / 24).max(1)) % w) % w;
    for (i, mm) in depth.iter_mut().enumerate() {
        let (x, y) = (i as u64 % w, i as u64 / w);
        *mm = if x < u64::from(HOLE_SIDE) && y < u64::from(HOLE_SIDE) {
            0
        } else if x >= wall_from {
            WALL_MM
        } else if x.abs_diff(pole_x) <= pole_half && y >= h / 4 {
            POLE_MM
        } else {
            BACKGROUND_MM
        };
    }
}

impl CameraSource for SyntheticSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self, into: &mut Frame) -> Result<FrameStatus, CameraError> {
        if self.frames.is_some_and(|n| self.next >= n) {
            return Ok(FrameStatus::EndOfStream);
        }
        self.render(self.next, into);
        self.next += 1;
        Ok(FrameStatus::Frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::Validate;

    #[test]
    fn pattern_has_the_documented_content() {
        let source = SyntheticSource::new((96, 54), (96, 54), 30, Some(3));
        let mut frame = Frame::default();
        source.render(0, &mut frame);
        let depth = frame.depth_mm();
        let at = |x: usize, y: usize| depth[y * 96 + x];
        assert_eq!(at(0, 0), 0, "hole");
        assert_eq!(at(95, 30), WALL_MM);
        assert_eq!(at(10, 5), BACKGROUND_MM);
        // Frame 0: pole centred at x = 48, from row 54 / 4 = 13 down.
        assert_eq!(at(48, 40), POLE_MM);
        assert_eq!(at(48, 5), BACKGROUND_MM);
        // Disc centred at (24, 27), white; gradient elsewhere: x = 95 is full red.
        let rgb = |x: usize, y: usize| &frame.rgb()[(y * 96 + x) * 3..(y * 96 + x) * 3 + 3];
        assert_eq!(rgb(24, 27), &[255, 255, 255]);
        assert_eq!(rgb(95, 0), &[255, 0, 64]);
        assert_eq!(rgb(0, 53), &[0, 255, 64]);
        assert_eq!(frame.stamp_ns, 0);
    }

    #[test]
    fn frames_move_stamp_and_end() {
        let mut source = SyntheticSource::new((32, 16), (16, 8), 10, Some(2)).starting_at(5);
        let mut a = Frame::default();
        let mut b = Frame::default();
        assert_eq!(source.next_frame(&mut a).unwrap(), FrameStatus::Frame);
        assert_eq!(source.next_frame(&mut b).unwrap(), FrameStatus::Frame);
        assert_eq!(source.next_frame(&mut b).unwrap(), FrameStatus::EndOfStream);
        assert_eq!((a.seq, a.stamp_ns), (0, 5));
        assert_eq!((b.seq, b.stamp_ns), (1, 100_000_005));
        assert_ne!(a.rgb(), b.rgb(), "the disc moves");
        assert_ne!(a.depth_mm(), b.depth_mm(), "the pole moves");
        assert_eq!(a.depth_size(), (16, 8));
        assert!(source.info().model.unwrap().validate().is_ok());
    }
}
