//! A recording as `gazepilot run` replays it: `camera.json`, `frames.jsonl` and two frame
//! images, cut from the input at `\n---\n` separators and written to a scratch directory
//! (`rgb.png` and `depth.png`, which `frames.jsonl` may name), then opened and read to the end.
#![no_main]

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use gazepilot::camera::{
    CameraSource, Frame, FrameStatus, ManualClock, Pacing, ReplayOptions, ReplaySource,
};
use libfuzzer_sys::fuzz_target;

const FILES: [&str; 4] = ["camera.json", "frames.jsonl", "rgb.png", "depth.png"];
const SEPARATOR: &[u8] = b"\n---\n";
/// More frames than a fuzz input describes on one pass: a looping replay must end here.
const MAX_FRAMES: usize = 16;

fn scratch() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().expect("a scratch dir").keep())
}

fuzz_target!(|data: &[u8]| {
    let dir = scratch();
    let mut parts = split(data).into_iter();
    for name in FILES {
        let part = parts.next().unwrap_or_default();
        std::fs::write(dir.join(name), part).expect("scratch writes");
    }
    let options = ReplayOptions {
        looping: data.first().is_some_and(|b| b & 1 == 1),
        pacing: Pacing::LockStep,
    };
    let Ok(mut replay) = ReplaySource::open(dir, options, Arc::new(ManualClock::new(0))) else {
        return;
    };
    let mut frame = Frame::new(1, 1, 1, 1);
    for _ in 0..MAX_FRAMES {
        match replay.next_frame(&mut frame) {
            Ok(FrameStatus::EndOfStream) | Err(_) => break,
            Ok(_) => {}
        }
    }
});

/// The input's parts between separators.
fn split(data: &[u8]) -> Vec<&[u8]> {
    let mut parts = Vec::new();
    let mut rest = data;
    while let Some(at) = rest.windows(SEPARATOR.len()).position(|w| w == SEPARATOR) {
        parts.push(&rest[..at]);
        rest = &rest[at + SEPARATOR.len()..];
    }
    parts.push(rest);
    parts
}
