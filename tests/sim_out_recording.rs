//! `gazepilot sim --out DIR` leaves `DIR/flight.mcap` without `--record`: the `mcap` crate and
//! the PyPI `mcap` reader (not ours) read it, and the summary says where it is and how to open
//! it in Foxglove.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use gazepilot::recording::topic;
use serde_json::Value;

mod common;
use common::{python, repo, require_module};

/// Topics a flight of a few seconds always writes to.
const BUSY: [&str; 6] = [
    topic::COLOUR,
    topic::DEPTH,
    topic::HEATMAP,
    topic::SETPOINTS,
    topic::TELEMETRY,
    topic::TICKS,
];

/// One short `gazepilot sim --out DIR` for all the tests here (they run in parallel): DIR and
/// what the command printed.
fn flown() -> &'static (PathBuf, String) {
    static FLOWN: OnceLock<(PathBuf, String)> = OnceLock::new();
    FLOWN.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("sim-out-recording");
        let _ = std::fs::remove_dir_all(&dir);
        let out = Command::new(env!("CARGO_BIN_EXE_gazepilot"))
            .args(["sim", "--camera", "active", "--seconds", "2", "--seed", "1"])
            .arg("--out")
            .arg(&dir)
            .output()
            .expect("gazepilot runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        (dir, String::from_utf8_lossy(&out.stdout).into_owned())
    })
}

/// Messages per topic as the recorder counted them, from the flight's summary JSON.
fn recorded_counts(dir: &Path) -> BTreeMap<String, u64> {
    let text = std::fs::read_to_string(dir.join("summary-active.json")).expect("the summary");
    let summary: Value = serde_json::from_str(&text).expect("summary JSON");
    serde_json::from_value(summary["recording"]["messages"].clone()).expect("per-topic counts")
}

#[test]
fn sim_out_leaves_a_flight_mcap_that_the_mcap_crate_reads() {
    let (dir, stdout) = flown();
    let path = dir.join("flight.mcap");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut counts = BTreeMap::<String, u64>::new();
    for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let message = message.expect("a whole message");
        *counts.entry(message.channel.topic.clone()).or_default() += 1;
    }
    for name in BUSY {
        assert!(
            counts.get(name).is_some_and(|&n| n > 0),
            "{name}: {counts:?}"
        );
    }
    assert_eq!(counts, recorded_counts(dir), "the reader and the recorder");
    let summary = mcap::Summary::read(&bytes)
        .expect("a readable summary section")
        .expect("a summary section: the file was closed");
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, counts.values().sum::<u64>());
    for name in counts.keys() {
        assert!(
            summary.channels.values().any(|c| &c.topic == name),
            "{name} has no channel in the summary"
        );
    }

    // The summary says where the file went and which layout opens it.
    let layout = "firmware-config/foxglove-layout.json";
    assert!(
        stdout.contains(&format!("recording: {}", path.display())),
        "{stdout}"
    );
    assert!(stdout.contains(layout), "{stdout}");
    assert!(repo().join(layout).is_file());
}

#[test]
fn sim_out_leaves_an_mcap_that_the_pypi_mcap_reader_opens() {
    let (dir, _) = flown();
    let python = python();
    require_module(&python, "mcap");
    require_module(&python, "mcap_protobuf");
    // make_reader over every message, decoded (tests/peers/mcap_reader.py).
    let out = Command::new(&python)
        .arg(repo().join("tests/peers/mcap_reader.py"))
        .arg(dir.join("flight.mcap"))
        .output()
        .expect("the reader runs");
    assert!(
        out.status.success(),
        "mcap_reader.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: Value = serde_json::from_slice(&out.stdout).expect("the reader prints JSON");
    let counts: BTreeMap<String, u64> = read["topics"]
        .as_object()
        .expect("topics")
        .iter()
        .map(|(name, t)| (name.clone(), t["messages"].as_u64().unwrap_or(0)))
        .collect();
    for name in BUSY {
        assert!(counts.get(name).is_some_and(|&n| n > 0), "{name}: {read}");
    }
    assert_eq!(counts, recorded_counts(dir), "the reader and the recorder");
    assert_eq!(read["message_count"].as_u64(), Some(counts.values().sum()));
}
