//! Recording and replay through the public camera API: bit-exact round trips, interrupted
//! recordings, broken files named in errors, looping and pacing, and the shipped fixture.

use gazepilot::bus::Validate;
use std::fs;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use gazepilot::camera::replay::{INDEX_FILE, META_FILE};
use gazepilot::camera::{
    record, CameraError, CameraSource, Frame, FrameStatus, ManualClock, Pacing, ReplayOptions,
    ReplaySource, SourceInfo, SyntheticSource,
};

const MS: u64 = 1_000_000;

/// A source of pseudo-random pixels (an LCG), so PNG round trips see every byte value and the
/// full 16-bit depth range, not just smooth patterns.
struct NoiseSource {
    info: SourceInfo,
    frames: u64,
    next: u64,
    state: u64,
}

impl NoiseSource {
    fn new(colour: (u32, u32), depth: (u32, u32), frames: u64) -> Self {
        Self {
            info: SourceInfo {
                description: "noise".to_string(),
                colour_width: colour.0,
                colour_height: colour.1,
                depth_width: depth.0,
                depth_height: depth.1,
                fps: Some(10.0),
                model: None,
            },
            frames,
            next: 0,
            state: 0x853c_49e6_748f_ea9b,
        }
    }

    fn random(&mut self) -> u64 {
        self.state = self
            .state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.state >> 33
    }
}

impl CameraSource for NoiseSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self, into: &mut Frame) -> Result<FrameStatus, CameraError> {
        if self.next >= self.frames {
            return Ok(FrameStatus::EndOfStream);
        }
        let info = self.info.clone();
        into.resize_colour(info.colour_width, info.colour_height);
        into.resize_depth(info.depth_width, info.depth_height);
        for i in 0..into.rgb().len() {
            let value = self.random() as u8;
            into.rgb_mut()[i] = value;
        }
        for i in 0..into.depth_mm().len() {
            let value = self.random() as u16;
            into.depth_mm_mut()[i] = value;
        }
        into.depth_mm_mut()[0] = 0;
        into.depth_mm_mut()[1] = u16::MAX;
        // Seq with a gap (a dropped frame at 2) and uneven stamps, as a live camera gives them.
        into.seq = if self.next >= 2 {
            self.next + 1
        } else {
            self.next
        };
        into.stamp_ns = 5_000 * MS + self.next * 100 * MS + self.next * self.next;
        self.next += 1;
        Ok(FrameStatus::Frame)
    }
}

fn collect(source: &mut dyn CameraSource, limit: usize) -> Vec<Frame> {
    let mut frames = Vec::new();
    for _ in 0..limit {
        let mut frame = Frame::default();
        match source.next_frame(&mut frame).unwrap() {
            FrameStatus::Frame => frames.push(frame),
            FrameStatus::EndOfStream => break,
        }
    }
    frames
}

fn record_all(source: &mut dyn CameraSource, dir: &Path) -> u64 {
    record(source, dir, None, |_| ControlFlow::Continue(()))
        .unwrap()
        .frames
}

fn open(dir: &Path, looping: bool, pacing: Pacing, clock: &ManualClock) -> ReplaySource {
    ReplaySource::open(
        dir,
        ReplayOptions { looping, pacing },
        Arc::new(clock.clone()),
    )
    .unwrap()
}

fn lock_step(dir: &Path) -> ReplaySource {
    open(dir, false, Pacing::LockStep, &ManualClock::new(0))
}

fn recording_of(frames: u64) -> (tempfile::TempDir, PathBuf, Vec<Frame>) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("rec");
    let mut source = NoiseSource::new((10, 6), (7, 5), frames);
    let expected = collect(&mut NoiseSource::new((10, 6), (7, 5), frames), 100);
    assert_eq!(record_all(&mut source, &dir), frames);
    (tmp, dir, expected)
}

/// The error of opening `dir` as a replay with the default options.
fn open_error(dir: &Path) -> CameraError {
    match ReplaySource::open(dir, ReplayOptions::default(), Arc::new(ManualClock::new(0))) {
        Ok(_) => panic!("{} opened as a replay", dir.display()),
        Err(e) => e,
    }
}

#[test]
fn recorded_frames_replay_bit_exactly_with_their_relative_stamps() {
    let (_tmp, dir, expected) = recording_of(4);
    let clock = ManualClock::new(777);
    let mut replay = open(&dir, false, Pacing::LockStep, &clock);
    assert_eq!(replay.info().colour_width, 10);
    assert_eq!(replay.info().depth_height, 5);
    let got = collect(&mut replay, 100);
    assert_eq!(got.len(), expected.len());
    let first = &expected[0];
    for (g, e) in got.iter().zip(&expected) {
        assert_eq!(g.rgb(), e.rgb(), "rgb of frame {}", e.seq);
        assert_eq!(g.depth_mm(), e.depth_mm(), "depth of frame {}", e.seq);
        assert_eq!(g.colour_size(), e.colour_size());
        assert_eq!(g.depth_size(), e.depth_size());
        assert_eq!(g.seq, e.seq - first.seq, "seq keeps the recorded gap");
        assert_eq!(g.stamp_ns, 777 + (e.stamp_ns - first.stamp_ns));
    }
    let mut frame = Frame::default();
    assert_eq!(
        replay.next_frame(&mut frame).unwrap(),
        FrameStatus::EndOfStream
    );
    assert_eq!(
        replay.next_frame(&mut frame).unwrap(),
        FrameStatus::EndOfStream
    );
}

#[test]
fn replay_reuses_the_frame_buffers() {
    let (_tmp, dir, _) = recording_of(3);
    let mut replay = lock_step(&dir);
    let mut frame = Frame::default();
    replay.next_frame(&mut frame).unwrap();
    let pointers = (frame.rgb().as_ptr(), frame.depth_mm().as_ptr());
    replay.next_frame(&mut frame).unwrap();
    assert_eq!(pointers, (frame.rgb().as_ptr(), frame.depth_mm().as_ptr()));
}

#[test]
fn an_interrupted_recording_replays_its_complete_frames() {
    let (_tmp, dir, expected) = recording_of(4);
    let index = dir.join(INDEX_FILE);
    let text = fs::read_to_string(&index).unwrap();
    // Cut the last line in half, as a kill during its write would.
    let last_line_start = text.trim_end().rfind('\n').unwrap() + 1;
    let cut = last_line_start + (text.len() - last_line_start) / 2;
    fs::write(&index, &text[..cut]).unwrap();
    let got = collect(&mut lock_step(&dir), 100);
    assert_eq!(got.len(), 3);
    for (g, e) in got.iter().zip(&expected) {
        assert_eq!((g.rgb(), g.depth_mm()), (e.rgb(), e.depth_mm()));
    }
}

#[test]
fn a_bad_complete_index_line_is_an_error_with_its_number() {
    let (_tmp, dir, _) = recording_of(3);
    let index = dir.join(INDEX_FILE);
    let mut lines: Vec<String> = fs::read_to_string(&index)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    lines[1] = "{\"seq\": 1, \"stamp_ns\": \"soon\"}".to_string();
    fs::write(&index, lines.join("\n") + "\n").unwrap();
    let err = open_error(&dir);
    let message = err.to_string();
    assert!(message.contains("frames.jsonl line 2"), "{message}");
}

#[test]
fn stamps_going_backwards_are_rejected() {
    let (_tmp, dir, _) = recording_of(3);
    let index = dir.join(INDEX_FILE);
    let text = fs::read_to_string(&index).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.swap(1, 2);
    fs::write(&index, lines.join("\n") + "\n").unwrap();
    let err = open_error(&dir);
    assert!(err.to_string().contains("line 3"), "{err}");
}

#[test]
fn a_missing_frame_file_is_named_when_the_replay_opens() {
    let (_tmp, dir, _) = recording_of(3);
    fs::remove_file(dir.join("depth/000002.png")).unwrap();
    let err = open_error(&dir);
    let message = err.to_string();
    assert!(message.contains("depth/000002.png"), "{message}");
    assert!(message.contains("missing"), "{message}");
}

#[test]
fn corrupt_and_truncated_frame_files_are_named_when_read() {
    let (_tmp, dir, _) = recording_of(3);
    fs::write(dir.join("rgb/000001.png"), b"not a png at all").unwrap();
    let depth = dir.join("depth/000002.png");
    let bytes = fs::read(&depth).unwrap();
    fs::write(&depth, &bytes[..bytes.len() / 2]).unwrap();

    let mut replay = lock_step(&dir);
    let mut frame = Frame::default();
    replay.next_frame(&mut frame).unwrap();
    let err = replay.next_frame(&mut frame).unwrap_err();
    assert!(matches!(err, CameraError::FrameFile { .. }), "{err}");
    assert!(err.to_string().contains("rgb/000001.png"), "{err}");

    let mut replay = lock_step(&dir);
    replay.next_frame(&mut frame).unwrap();
    let _ = replay.next_frame(&mut frame);
    let err = replay.next_frame(&mut frame).unwrap_err();
    assert!(err.to_string().contains("depth/000002.png"), "{err}");
}

#[test]
fn frames_of_the_wrong_size_or_type_are_reported_with_both_sizes() {
    let (_tmp, dir, _) = recording_of(2);
    image::RgbImage::new(12, 6)
        .save(dir.join("rgb/000000.png"))
        .unwrap();
    image::GrayImage::new(7, 5)
        .save(dir.join("depth/000001.png"))
        .unwrap();
    let mut replay = lock_step(&dir);
    let mut frame = Frame::default();
    let err = replay.next_frame(&mut frame).unwrap_err();
    let message = err.to_string();
    assert!(matches!(err, CameraError::FrameSize { .. }), "{message}");
    assert!(
        message.contains("rgb/000000.png") && message.contains("12x6") && message.contains("10x6"),
        "{message}"
    );
    let err = replay.next_frame(&mut frame).unwrap_err();
    let message = err.to_string();
    assert!(
        message.contains("depth/000001.png") && message.contains("L16"),
        "{message}"
    );
}

#[test]
fn a_missing_directory_or_metadata_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("no-such-recording");
    let err = open_error(&missing);
    assert!(matches!(err, CameraError::ReplayDir { .. }), "{err}");
    assert!(err.to_string().contains("no-such-recording"), "{err}");

    let (_tmp, dir, _) = recording_of(1);
    fs::remove_file(dir.join(META_FILE)).unwrap();
    let err = open_error(&dir);
    assert!(err.to_string().contains("camera.json"), "{err}");
}

#[test]
fn looping_continues_seq_and_stamps_past_the_end() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("rec");
    // Three frames 100 ms apart: a pass is 300 ms (two gaps plus one period).
    record_all(
        &mut SyntheticSource::new((16, 8), (8, 4), 10, Some(3)),
        &dir,
    );
    let mut replay = open(&dir, true, Pacing::LockStep, &ManualClock::new(0));
    let got = collect(&mut replay, 7);
    let seqs: Vec<u64> = got.iter().map(|f| f.seq).collect();
    let stamps: Vec<u64> = got.iter().map(|f| f.stamp_ns / MS).collect();
    assert_eq!(seqs, [0, 1, 2, 3, 4, 5, 6]);
    assert_eq!(stamps, [0, 100, 200, 300, 400, 500, 600]);
    assert_eq!(got[3].rgb(), got[0].rgb());
    assert_eq!(got[5].depth_mm(), got[2].depth_mm());
}

#[test]
fn real_time_pacing_hands_out_the_newest_due_frame_and_skips_late_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("rec");
    record_all(
        &mut SyntheticSource::new((16, 8), (8, 4), 10, Some(5)),
        &dir,
    );
    let reference = SyntheticSource::new((16, 8), (8, 4), 10, None);
    let clock = ManualClock::new(1_000 * MS);
    let mut replay = open(&dir, false, Pacing::RealTime, &clock);
    let mut frame = Frame::default();

    replay.next_frame(&mut frame).unwrap();
    assert_eq!((frame.seq, frame.stamp_ns), (0, 1_000 * MS));

    // 250 ms later frames 1 and 2 are due: a live camera would hand out frame 2.
    clock.set_ns(1_250 * MS);
    replay.next_frame(&mut frame).unwrap();
    assert_eq!((frame.seq, frame.stamp_ns), (2, 1_200 * MS));
    let mut expected = Frame::default();
    reference.render(2, &mut expected);
    assert_eq!(frame.rgb(), expected.rgb());

    // Long after the end: the last frame, then the end of the stream.
    clock.set_ns(9_000 * MS);
    replay.next_frame(&mut frame).unwrap();
    assert_eq!(frame.seq, 4);
    assert_eq!(
        replay.next_frame(&mut frame).unwrap(),
        FrameStatus::EndOfStream
    );
}

#[test]
fn record_stops_at_max_frames_or_when_the_callback_breaks() {
    let tmp = tempfile::tempdir().unwrap();
    let mut endless = SyntheticSource::new((16, 8), (8, 4), 30, None);
    let summary = record(&mut endless, &tmp.path().join("a"), Some(3), |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!((summary.frames, summary.end_of_stream), (3, false));
    assert_eq!(summary.duration_ns, 2 * 33_333_333);

    let mut seen = Vec::new();
    let summary = record(&mut endless, &tmp.path().join("b"), None, |p| {
        seen.push(p.frames);
        if p.frames == 2 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .unwrap();
    assert_eq!(summary.frames, 2);
    assert_eq!(seen, [1, 2]);
    assert_eq!(lock_step(&tmp.path().join("b")).len(), 2);

    let mut short = SyntheticSource::new((16, 8), (8, 4), 30, Some(2));
    let summary = record(&mut short, &tmp.path().join("c"), Some(10), |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!((summary.frames, summary.end_of_stream), (2, true));
}

#[test]
fn record_counts_dropped_frames_from_seq_gaps() {
    let tmp = tempfile::tempdir().unwrap();
    let mut source = NoiseSource::new((4, 2), (2, 2), 4);
    let mut last = None;
    record(&mut source, &tmp.path().join("rec"), None, |p| {
        last = Some(*p);
        ControlFlow::Continue(())
    })
    .unwrap();
    // NoiseSource skips seq 2: seqs 0, 1, 3, 4.
    assert_eq!(last.unwrap().dropped, 1);
    assert_eq!(last.unwrap().frames, 4);
}

#[test]
fn record_refuses_to_overwrite_a_recording() {
    let (_tmp, dir, _) = recording_of(1);
    let err = record(
        &mut NoiseSource::new((10, 6), (7, 5), 1),
        &dir,
        None,
        |_| ControlFlow::Continue(()),
    )
    .unwrap_err();
    assert!(err.to_string().contains("already"), "{err}");
    assert_eq!(lock_step(&dir).len(), 1, "the old recording is intact");
}

#[test]
fn record_rejects_a_frame_that_changes_size() {
    let tmp = tempfile::tempdir().unwrap();
    let source = SyntheticSource::new((16, 8), (8, 4), 30, None);
    let mut recorder =
        gazepilot::camera::Recorder::create(&tmp.path().join("rec"), source.info()).unwrap();
    let mut frame = Frame::default();
    source.render(0, &mut frame);
    recorder.write(&frame).unwrap();
    frame.resize_depth(9, 4);
    let err = recorder.write(&frame).unwrap_err();
    assert!(
        err.to_string().contains("9x4") && err.to_string().contains("8x4"),
        "{err}"
    );
    assert_eq!(recorder.frames(), 1);
}

// The fixture under tests/fixtures/replay: four frames of the synthetic pattern at 96x54.

const FIXTURE_FRAMES: u64 = 4;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/replay")
}

fn fixture_pattern() -> SyntheticSource {
    SyntheticSource::new((96, 54), (96, 54), 30, Some(FIXTURE_FRAMES))
}

#[test]
fn the_replay_fixture_holds_the_synthetic_pattern() {
    let mut replay = lock_step(&fixture_dir());
    let info = replay.info().clone();
    assert_eq!((info.colour_width, info.colour_height), (96, 54));
    assert_eq!((info.depth_width, info.depth_height), (96, 54));
    assert!(info.model.is_some_and(|m| m.validate().is_ok()));
    let got = collect(&mut replay, 100);
    assert_eq!(got.len() as u64, FIXTURE_FRAMES);
    let pattern = fixture_pattern();
    for (i, frame) in got.iter().enumerate() {
        let mut expected = Frame::default();
        pattern.render(i as u64, &mut expected);
        assert_eq!(frame.rgb(), expected.rgb(), "rgb of fixture frame {i}");
        assert_eq!(frame.depth_mm(), expected.depth_mm(), "depth of frame {i}");
        assert_eq!(frame.stamp_ns, expected.stamp_ns);
    }
}

/// Rewrites the fixture: `cargo test --release --test camera_replay -- --ignored regenerate`.
#[test]
#[ignore = "rewrites tests/fixtures/replay"]
fn regenerate_replay_fixture() {
    let dir = fixture_dir();
    if dir.exists() {
        fs::remove_dir_all(&dir).unwrap();
    }
    assert_eq!(record_all(&mut fixture_pattern(), &dir), FIXTURE_FRAMES);
}
