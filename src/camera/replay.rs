//! Replays a recording made by [`super::record`](mod@super::record) as a [`CameraSource`].
//!
//! # Recording layout (version 1)
//!
//! ```text
//! DIR/
//! ├── camera.json        {"format": "gazepilot-replay", "version": 1, "source": {...}}
//! ├── frames.jsonl       one line per frame, in capture order:
//! │                      {"seq":0,"stamp_ns":1234,"rgb":"rgb/000000.png","depth":"depth/000000.png"}
//! ├── rgb/000000.png     8-bit RGB PNG, colour_width x colour_height
//! └── depth/000000.png   16-bit greyscale PNG, depth_width x depth_height, millimetres, 0 = none
//! ```
//!
//! - `camera.json`'s `source` is a [`SourceInfo`]: the two image sizes, the nominal frame rate
//!   and, when known, the intrinsics and depth-to-colour extrinsics (the perception table's
//!   [`crate::perception::CameraModelConfig`] format).
//! - `frames.jsonl`: `seq` is the source's sequence number (strictly increasing; gaps are frames
//!   the source dropped), `stamp_ns` its monotonic capture time in nanoseconds (non-decreasing;
//!   only differences matter), `rgb` and `depth` are paths relative to `DIR`. The recorder
//!   appends and flushes one line per frame after both images are written, so an interrupted
//!   recording ends in at most one partial line, which replay ignores with a warning.
//!
//! To convert other data, write this layout: any tool that writes 8-bit RGB and 16-bit
//! greyscale PNGs will do.
//!
//! # Timing
//!
//! Replayed frames are stamped on the injected clock: the first frame at the clock's time when
//! it is first asked for, each later one offset by its recorded time difference (and, when
//! looping, by the recording's length plus one frame period per completed pass). `seq` is the
//! recorded sequence number relative to the first frame, continued across passes. See
//! [`Pacing`] for real-time and lock-step replay.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::time::Duration;

use image::codecs::png::PngDecoder;
use image::{ColorType, ImageDecoder};
use serde::{Deserialize, Serialize};

use super::config::Pacing;
use super::{CameraError, CameraSource, Frame, FrameStatus, SourceInfo};
use crate::bus::Validate;
use crate::time::ClockRef;

/// `camera.json`'s `format` value.
pub const FORMAT_NAME: &str = "gazepilot-replay";
/// The layout version this module reads and [`super::record`](mod@super::record) writes.
pub const FORMAT_VERSION: u32 = 1;
pub const META_FILE: &str = "camera.json";
pub const INDEX_FILE: &str = "frames.jsonl";

/// Frame period assumed for a one-frame recording without a nominal rate (30 Hz).
const DEFAULT_PERIOD_NS: u64 = 33_333_333;
/// Shortest frame period assumed between loop passes, so a loop always moves time forward.
const MIN_PERIOD_NS: u64 = 1_000_000;

/// `camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingMeta {
    pub format: String,
    pub version: u32,
    pub source: SourceInfo,
}

/// One line of `frames.jsonl`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndexEntry {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Colour PNG, relative to the recording directory.
    pub rgb: String,
    /// Depth PNG, relative to the recording directory.
    pub depth: String,
}

/// How to replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplayOptions {
    /// Start again at the end instead of reporting [`FrameStatus::EndOfStream`].
    pub looping: bool,
    pub pacing: Pacing,
}

/// An index entry resolved against the recording directory.
#[derive(Debug, Clone)]
struct IndexedFrame {
    seq: u64,
    stamp_ns: u64,
    rgb: PathBuf,
    depth: PathBuf,
}

/// A recording directory as a camera.
pub struct ReplaySource {
    frames: Vec<IndexedFrame>,
    info: SourceInfo,
    options: ReplayOptions,
    clock: ClockRef,
    /// Frames delivered or skipped so far, over all passes.
    position: u64,
    /// Clock time of the first frame, set on the first request.
    base_ns: Option<u64>,
    /// How far each pass shifts stamps: the recording's length plus one frame period.
    pass_ns: u64,
    /// How far each pass shifts `seq`.
    pass_seq: u64,
    /// Reused buffer for the big-endian-decoded depth PNG bytes.
    depth_bytes: Vec<u8>,
}

impl ReplaySource {
    /// Reads `camera.json` and `frames.jsonl` and checks that every frame file exists, so that a
    /// broken recording fails here rather than mid-flight.
    pub fn open(dir: &Path, options: ReplayOptions, clock: ClockRef) -> Result<Self, CameraError> {
        let listing = std::fs::metadata(dir).map_err(|source| CameraError::ReplayDir {
            dir: dir.to_path_buf(),
            source,
        })?;
        if !listing.is_dir() {
            return Err(CameraError::ReplayDir {
                dir: dir.to_path_buf(),
                source: std::io::Error::other("not a directory"),
            });
        }
        let meta = read_meta(&dir.join(META_FILE))?;
        let frames = read_index(dir, &dir.join(INDEX_FILE))?;
        let first = &frames[0];
        let last = &frames[frames.len() - 1];
        let span_ns = last.stamp_ns - first.stamp_ns;
        let period_ns = if frames.len() > 1 {
            span_ns / (frames.len() as u64 - 1)
        } else {
            meta.source
                .fps
                .filter(|fps| fps.is_finite() && *fps > 0.0)
                .map_or(DEFAULT_PERIOD_NS, |fps| (1e9 / f64::from(fps)) as u64)
        };
        let pass_ns = span_ns + period_ns.max(MIN_PERIOD_NS);
        let pass_seq = last.seq - first.seq + 1;
        let info = SourceInfo {
            description: format!("replay {}", dir.display()),
            ..meta.source
        };
        let depth_bytes = vec![0; info.depth_width as usize * info.depth_height as usize * 2];
        Ok(Self {
            frames,
            info,
            options,
            clock,
            position: 0,
            base_ns: None,
            pass_ns,
            pass_seq,
            depth_bytes,
        })
    }

    /// Frames in one pass of the recording.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    fn count(&self) -> u64 {
        self.frames.len() as u64
    }

    fn has(&self, position: u64) -> bool {
        self.options.looping || position < self.count()
    }

    /// The replay stamp of the frame at `position` (over all passes).
    fn due_ns(&self, base_ns: u64, position: u64) -> u64 {
        let pass = position / self.count();
        let frame = &self.frames[(position % self.count()) as usize];
        base_ns
            .saturating_add(frame.stamp_ns - self.frames[0].stamp_ns)
            .saturating_add(pass.saturating_mul(self.pass_ns))
    }

    fn replay_seq(&self, position: u64) -> u64 {
        let pass = position / self.count();
        let frame = &self.frames[(position % self.count()) as usize];
        (frame.seq - self.frames[0].seq) + pass * self.pass_seq
    }
}

impl CameraSource for ReplaySource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self, into: &mut Frame) -> Result<FrameStatus, CameraError> {
        if !self.has(self.position) {
            return Ok(FrameStatus::EndOfStream);
        }
        let base_ns = *self.base_ns.get_or_insert_with(|| self.clock.now_ns());
        if self.options.pacing == Pacing::RealTime {
            let now = self.clock.now_ns();
            // A live camera hands out its newest frame: skip those whose successor is due too.
            while self.has(self.position + 1) && self.due_ns(base_ns, self.position + 1) <= now {
                self.position += 1;
            }
            let due = self.due_ns(base_ns, self.position);
            if due > now {
                std::thread::sleep(Duration::from_nanos(due - now));
            }
        }
        let position = self.position;
        let index = (position % self.count()) as usize;
        // Move on before reading, so a caller that logs a broken frame and goes on gets the next.
        self.position += 1;
        into.resize_colour(self.info.colour_width, self.info.colour_height);
        into.resize_depth(self.info.depth_width, self.info.depth_height);
        let entry = &self.frames[index];
        read_rgb_png(
            &entry.rgb,
            (self.info.colour_width, self.info.colour_height),
            into.rgb_mut(),
        )?;
        read_depth_png(
            &entry.depth,
            (self.info.depth_width, self.info.depth_height),
            &mut self.depth_bytes,
            into.depth_mm_mut(),
        )?;
        into.seq = self.replay_seq(position);
        into.stamp_ns = self.due_ns(base_ns, position);
        Ok(FrameStatus::Frame)
    }
}

fn read_meta(path: &Path) -> Result<RecordingMeta, CameraError> {
    let meta_error = |message: String| CameraError::Metadata {
        path: path.to_path_buf(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| {
        meta_error(format!(
            "cannot read: {e} (expected the recording's {META_FILE})"
        ))
    })?;
    let meta: RecordingMeta = serde_json::from_str(&text)
        .map_err(|e| meta_error(format!("not a valid {META_FILE}: {e}")))?;
    if meta.format != FORMAT_NAME || meta.version != FORMAT_VERSION {
        return Err(meta_error(format!(
            "format {:?} version {}, expected {FORMAT_NAME:?} version {FORMAT_VERSION}",
            meta.format, meta.version
        )));
    }
    let info = &meta.source;
    for (what, w, h) in [
        ("colour", info.colour_width, info.colour_height),
        ("depth", info.depth_width, info.depth_height),
    ] {
        if w == 0 || h == 0 {
            return Err(meta_error(format!(
                "{what} size {w}x{h}, expected a non-empty image"
            )));
        }
    }
    if let Some(model) = &info.model {
        model
            .validate_at("source.model")
            .map_err(|e| meta_error(e.to_string()))?;
    }
    Ok(meta)
}

/// Parses `frames.jsonl`. A last line without its newline is an interrupted write: ignored when
/// it does not parse. Every other bad line is an error naming its number.
fn read_index(dir: &Path, path: &Path) -> Result<Vec<IndexedFrame>, CameraError> {
    let text = std::fs::read_to_string(path).map_err(|e| CameraError::Metadata {
        path: path.to_path_buf(),
        message: format!("cannot read: {e} (expected the recording's {INDEX_FILE})"),
    })?;
    let index_error = |line: usize, message: String| CameraError::Index {
        path: path.to_path_buf(),
        line,
        message,
    };
    let complete = text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    let mut frames: Vec<IndexedFrame> = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        let number = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let entry: IndexEntry = match serde_json::from_str(line) {
            Ok(entry) => entry,
            Err(_) if !complete && number == lines.len() => {
                tracing::warn!(
                    index = %path.display(),
                    line = number,
                    "ignoring a truncated last index line (an interrupted recording)"
                );
                break;
            }
            Err(e) => {
                return Err(index_error(
                    number,
                    format!(
                    "{e}; expected {{\"seq\": N, \"stamp_ns\": N, \"rgb\": FILE, \"depth\": FILE}}"
                ),
                ))
            }
        };
        if let Some(previous) = frames.last() {
            if entry.seq <= previous.seq {
                return Err(index_error(
                    number,
                    format!(
                        "seq {} after {}, expected strictly increasing",
                        entry.seq, previous.seq
                    ),
                ));
            }
            if entry.stamp_ns < previous.stamp_ns {
                return Err(index_error(
                    number,
                    format!(
                        "stamp_ns {} after {}, expected non-decreasing",
                        entry.stamp_ns, previous.stamp_ns
                    ),
                ));
            }
        }
        let rgb = resolve(dir, &entry.rgb).map_err(|m| index_error(number, m))?;
        let depth = resolve(dir, &entry.depth).map_err(|m| index_error(number, m))?;
        frames.push(IndexedFrame {
            seq: entry.seq,
            stamp_ns: entry.stamp_ns,
            rgb,
            depth,
        });
    }
    if frames.is_empty() {
        return Err(CameraError::Metadata {
            path: path.to_path_buf(),
            message: "holds no complete frame, expected at least one".to_string(),
        });
    }
    Ok(frames)
}

/// Joins a relative frame path to the directory and checks that the file exists.
fn resolve(dir: &Path, relative: &str) -> Result<PathBuf, String> {
    let relative_path = Path::new(relative);
    if relative.is_empty() || relative_path.is_absolute() {
        return Err(format!(
            "frame path {relative:?}, expected a path relative to the recording directory"
        ));
    }
    let path = dir.join(relative_path);
    if !path.is_file() {
        return Err(format!("frame file {} is missing", path.display()));
    }
    Ok(path)
}

fn frame_file_error(path: &Path, message: String) -> CameraError {
    CameraError::FrameFile {
        path: path.to_path_buf(),
        message,
    }
}

/// Opens a PNG and checks its size and colour type before any pixel is decoded.
fn open_png(
    path: &Path,
    what: &'static str,
    expected_size: (u32, u32),
    expected_type: ColorType,
) -> Result<PngDecoder<BufReader<File>>, CameraError> {
    let file = File::open(path).map_err(|e| frame_file_error(path, format!("cannot open: {e}")))?;
    let decoder = PngDecoder::new(BufReader::new(file))
        .map_err(|e| frame_file_error(path, format!("not a readable PNG: {e}")))?;
    let size = decoder.dimensions();
    if size != expected_size {
        return Err(CameraError::FrameSize {
            what,
            path: path.to_path_buf(),
            got: size,
            expected: expected_size,
        });
    }
    if decoder.color_type() != expected_type {
        return Err(frame_file_error(
            path,
            format!(
                "colour type {:?}, expected {expected_type:?} ({what})",
                decoder.color_type()
            ),
        ));
    }
    Ok(decoder)
}

/// Decodes an 8-bit RGB PNG straight into `rgb`.
pub fn read_rgb_png(path: &Path, size: (u32, u32), rgb: &mut [u8]) -> Result<(), CameraError> {
    let decoder = open_png(path, "colour image", size, ColorType::Rgb8)?;
    decoder
        .read_image(rgb)
        .map_err(|e| frame_file_error(path, format!("corrupt PNG data: {e}")))
}

/// Decodes a 16-bit greyscale PNG into millimetres, through the reusable `scratch` bytes.
pub fn read_depth_png(
    path: &Path,
    expected_size: (u32, u32),
    scratch: &mut Vec<u8>,
    depth_mm: &mut [u16],
) -> Result<(), CameraError> {
    let decoder = open_png(path, "depth image", expected_size, ColorType::L16)?;
    scratch.resize(depth_mm.len() * 2, 0);
    decoder
        .read_image(scratch)
        .map_err(|e| frame_file_error(path, format!("corrupt PNG data: {e}")))?;
    // `read_image` yields native-endian 16-bit values.
    for (value, bytes) in depth_mm.iter_mut().zip(scratch.chunks_exact(2)) {
        *value = u16::from_ne_bytes([bytes[0], bytes[1]]);
    }
    Ok(())
}
