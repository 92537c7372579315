//! Writes frames in the replay layout (documented in [`super::replay`]), for `gazepilot record`.
//!
//! Nothing recorded is lost when the recorder is interrupted: each frame's two PNGs are written
//! and flushed before its index line, and the index line is appended with one write and flushed
//! at once, so a killed recording ends in complete frames plus at most one partial index line,
//! which replay ignores. [`Recorder::finish`] also syncs the index to disk.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

use super::replay::{
    IndexEntry, RecordingMeta, FORMAT_NAME, FORMAT_VERSION, INDEX_FILE, META_FILE,
};
use super::{CameraError, CameraSource, Frame, FrameStatus, SourceInfo};

const RGB_DIR: &str = "rgb";
const DEPTH_DIR: &str = "depth";

/// Appends frames to a new recording directory.
pub struct Recorder {
    dir: PathBuf,
    index_path: PathBuf,
    index: File,
    info: SourceInfo,
    frames: u64,
    first_stamp_ns: Option<u64>,
    last_stamp_ns: u64,
    /// Reused buffer for the depth image as native-endian bytes (the PNG encoder's input).
    depth_bytes: Vec<u8>,
    /// Reused buffer for one index line.
    line: Vec<u8>,
}

fn record_error(path: &Path, message: impl Into<String>) -> CameraError {
    CameraError::Record {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl Recorder {
    /// Creates `dir` (and its parents) and writes `camera.json`. Refuses a directory that
    /// already holds a recording, so nothing is overwritten.
    pub fn create(dir: &Path, info: &SourceInfo) -> Result<Self, CameraError> {
        let index_path = dir.join(INDEX_FILE);
        if index_path.exists() {
            return Err(record_error(
                &index_path,
                "already exists: the directory holds a recording; choose a new directory",
            ));
        }
        for sub in [RGB_DIR, DEPTH_DIR] {
            let path = dir.join(sub);
            std::fs::create_dir_all(&path)
                .map_err(|e| record_error(&path, format!("cannot create directory: {e}")))?;
        }
        let meta = RecordingMeta {
            format: FORMAT_NAME.to_string(),
            version: FORMAT_VERSION,
            source: info.clone(),
        };
        let meta_path = dir.join(META_FILE);
        let text = serde_json::to_string_pretty(&meta)
            .map_err(|e| record_error(&meta_path, format!("cannot serialise: {e}")))?;
        std::fs::write(&meta_path, text + "\n")
            .map_err(|e| record_error(&meta_path, format!("cannot write: {e}")))?;
        let index = OpenOptions::new()
            .append(true)
            .create_new(true)
            .open(&index_path)
            .map_err(|e| record_error(&index_path, format!("cannot create: {e}")))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            index_path,
            index,
            info: info.clone(),
            frames: 0,
            first_stamp_ns: None,
            last_stamp_ns: 0,
            depth_bytes: Vec::new(),
            line: Vec::with_capacity(128),
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Writes one frame: both PNGs, then its index line (flushed).
    pub fn write(&mut self, frame: &Frame) -> Result<(), CameraError> {
        let colour = (self.info.colour_width, self.info.colour_height);
        let depth = (self.info.depth_width, self.info.depth_height);
        let frame_path = |sub: &str| self.dir.join(sub);
        if frame.colour_size() != colour {
            return Err(CameraError::FrameSize {
                what: "recorded colour image",
                path: frame_path(RGB_DIR),
                got: frame.colour_size(),
                expected: colour,
            });
        }
        if frame.depth_size() != depth {
            return Err(CameraError::FrameSize {
                what: "recorded depth image",
                path: frame_path(DEPTH_DIR),
                got: frame.depth_size(),
                expected: depth,
            });
        }
        let rgb_name = format!("{RGB_DIR}/{:06}.png", self.frames);
        let depth_name = format!("{DEPTH_DIR}/{:06}.png", self.frames);
        write_png(
            &self.dir.join(&rgb_name),
            frame.rgb(),
            colour,
            ExtendedColorType::Rgb8,
        )?;
        self.depth_bytes.clear();
        self.depth_bytes
            .extend(frame.depth_mm().iter().flat_map(|mm| mm.to_ne_bytes()));
        write_png(
            &self.dir.join(&depth_name),
            &self.depth_bytes,
            depth,
            ExtendedColorType::L16,
        )?;
        let entry = IndexEntry {
            seq: frame.seq,
            stamp_ns: frame.stamp_ns,
            rgb: rgb_name,
            depth: depth_name,
        };
        self.line.clear();
        serde_json::to_writer(&mut self.line, &entry)
            .map_err(|e| record_error(&self.index_path, format!("cannot serialise: {e}")))?;
        self.line.push(b'\n');
        // One write per line: an interruption leaves at most this line partial.
        self.index
            .write_all(&self.line)
            .and_then(|()| self.index.flush())
            .map_err(|e| record_error(&self.index_path, format!("cannot append: {e}")))?;
        self.first_stamp_ns.get_or_insert(frame.stamp_ns);
        self.last_stamp_ns = frame.stamp_ns;
        self.frames += 1;
        Ok(())
    }

    /// Syncs the index to disk and reports what was written.
    pub fn finish(self) -> Result<RecordSummary, CameraError> {
        self.index
            .sync_all()
            .map_err(|e| record_error(&self.index_path, format!("cannot sync: {e}")))?;
        Ok(RecordSummary {
            dir: self.dir,
            frames: self.frames,
            duration_ns: self
                .first_stamp_ns
                .map_or(0, |first| self.last_stamp_ns - first),
            end_of_stream: false,
        })
    }
}

fn write_png(
    path: &Path,
    data: &[u8],
    (width, height): (u32, u32),
    colour: ExtendedColorType,
) -> Result<(), CameraError> {
    let file = File::create(path).map_err(|e| record_error(path, format!("cannot create: {e}")))?;
    let mut writer = BufWriter::new(file);
    // Fast compression: recording runs beside the flight pipeline at camera rate.
    PngEncoder::new_with_quality(&mut writer, CompressionType::Fast, FilterType::Adaptive)
        .write_image(data, width, height, colour)
        .map_err(|e| record_error(path, format!("cannot encode PNG: {e}")))?;
    writer
        .into_inner()
        .map_err(|e| record_error(path, format!("cannot write: {}", e.error())))?;
    Ok(())
}

/// Progress of [`record`], passed to its callback after each frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordProgress {
    pub frames: u64,
    /// The last frame's stamp minus the first's.
    pub recorded_ns: u64,
    /// Frames the source dropped so far (gaps in `seq`).
    pub dropped: u64,
}

/// What [`record`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordSummary {
    pub dir: PathBuf,
    pub frames: u64,
    /// The last frame's stamp minus the first's.
    pub duration_ns: u64,
    /// The source ran out (a replay) before `max_frames` or a stop from the callback.
    pub end_of_stream: bool,
}

/// Records frames from `source` into the new directory `dir` until `max_frames` frames are
/// written, the source ends, or `progress` returns [`ControlFlow::Break`] (for a Ctrl-C flag or
/// a duration limit). The frame buffer is reused, so capture itself does not allocate.
pub fn record(
    source: &mut dyn CameraSource,
    dir: &Path,
    max_frames: Option<u64>,
    mut progress: impl FnMut(&RecordProgress) -> ControlFlow<()>,
) -> Result<RecordSummary, CameraError> {
    let info = source.info().clone();
    let mut recorder = Recorder::create(dir, &info)?;
    let mut frame = Frame::new(
        info.colour_width,
        info.colour_height,
        info.depth_width,
        info.depth_height,
    );
    let mut end_of_stream = false;
    let mut first_seq = None;
    while max_frames.is_none_or(|max| recorder.frames() < max) {
        match source.next_frame(&mut frame)? {
            FrameStatus::EndOfStream => {
                end_of_stream = true;
                break;
            }
            FrameStatus::Frame => recorder.write(&frame)?,
        }
        let first = *first_seq.get_or_insert(frame.seq);
        let report = RecordProgress {
            frames: recorder.frames(),
            recorded_ns: recorder.last_stamp_ns - recorder.first_stamp_ns.unwrap_or(0),
            dropped: (frame.seq.saturating_sub(first) + 1).saturating_sub(recorder.frames()),
        };
        if progress(&report).is_break() {
            break;
        }
    }
    let mut summary = recorder.finish()?;
    summary.end_of_stream = end_of_stream;
    Ok(summary)
}
