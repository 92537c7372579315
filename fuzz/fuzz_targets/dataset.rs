//! An eye-tracking dataset as `gazepilot eval` loads it: `fixations.json`, then `split.json`
//! (the input's two parts around the first `\n---\n`) and every split it names.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use gazepilot::eval::dataset::Dataset;
use libfuzzer_sys::fuzz_target;

const SEPARATOR: &[u8] = b"\n---\n";

fn scratch() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().expect("a scratch dir").keep())
}

fuzz_target!(|data: &[u8]| {
    let (fixations, split) = match data.windows(SEPARATOR.len()).position(|w| w == SEPARATOR) {
        Some(at) => (&data[..at], &data[at + SEPARATOR.len()..]),
        None => (data, &[][..]),
    };
    let Ok(text) = std::str::from_utf8(fixations) else {
        return;
    };
    let dir = scratch();
    std::fs::write(dir.join("split.json"), split).expect("scratch writes");
    let Ok(dataset) = Dataset::from_json(dir, text) else {
        return;
    };
    for name in ["all", "train", "val", "test"] {
        if let Ok(images) = dataset.split(name) {
            for image in images {
                let _ = dataset.stimulus_path(image);
            }
        }
    }
});
