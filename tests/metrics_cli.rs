//! `gazepilot metrics` and `gazepilot eval` end to end, on the shipped fixtures only.

use serde_json::Value;
use std::process::Command;

const MINI: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/osie-mini");
const KEYS: [&str; 7] = [
    "levenshtein",
    "scanmatch",
    "hausdorff",
    "frechet",
    "dtw",
    "fastdtw",
    "tde",
];

fn gazepilot(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gazepilot"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("the gazepilot binary runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn metrics_prints_one_object_per_pair_and_rejects_bad_fields() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = dir.path().join("pairs.json");
    std::fs::write(
        &pairs,
        r#"{"width": 800, "height": 600, "pairs": [
            {"a": [[100, 100, 200], [400, 300, 250]], "b": [[100, 100, 200], [400, 300, 250]]},
            {"a": [[100, 100, 200]], "b": [[103, 104, 90], [700, 500, 100]]}]}"#,
    )
    .unwrap();
    let (ok, stdout, stderr) = gazepilot(&["metrics", pairs.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    for line in &lines {
        assert_eq!(line.as_object().unwrap().len(), KEYS.len());
        KEYS.iter()
            .for_each(|k| assert!(line[k].is_number(), "{k} in {line}"));
    }
    assert_eq!(lines[0]["levenshtein"], 0);
    assert_eq!(lines[0]["scanmatch"], 1.0);
    assert_eq!(lines[1]["levenshtein"], 1);

    std::fs::write(
        &pairs,
        r#"{"width": 800, "height": 600, "pairs": [{"a": [[1, 2, 3]], "b": [[1]]}]}"#,
    )
    .unwrap();
    let (ok, _, stderr) = gazepilot(&["metrics", pairs.to_str().unwrap()]);
    assert!(!ok);
    assert!(stderr.contains("pairs[0].b[0]"), "{stderr}");
}

fn eval_json(baseline: &str) -> Value {
    let (ok, stdout, stderr) =
        gazepilot(&["eval", "--dataset", MINI, "--baseline", baseline, "--json"]);
    assert!(ok, "{stderr}");
    serde_json::from_str(stdout.trim()).unwrap()
}

#[test]
fn eval_json_has_the_documented_shape_for_each_baseline() {
    let human = eval_json("human");
    let centre = eval_json("center");
    let itti = eval_json("itti-koch");
    for report in [&human, &centre, &itti] {
        assert_eq!(report.as_object().unwrap().len(), 2);
        for side in ["model", "human"] {
            let metrics = report[side].as_object().unwrap();
            assert_eq!(metrics.len(), KEYS.len());
            for key in KEYS {
                assert!(
                    report[side][key]["mean"].is_f64() && report[side][key]["std"].is_f64(),
                    "{side}.{key}"
                );
            }
        }
    }
    // The human row is the same whatever is evaluated; as the model it is itself.
    assert_eq!(human["model"], human["human"]);
    assert_eq!(centre["human"], human["human"]);
    // A centre-only scanpath repeats one grid cell, so it cannot match humans better than they
    // match each other on ScanMatch, and it is a different model from Itti-Koch.
    let scanmatch = |r: &Value| r["model"]["scanmatch"]["mean"].as_f64().unwrap();
    assert!(scanmatch(&centre) < scanmatch(&human));
    assert_ne!(centre["model"], itti["model"]);
}

#[test]
fn eval_writes_the_markdown_table_and_prints_the_text_table() {
    let dir = tempfile::tempdir().unwrap();
    let md = dir.path().join("table.md");
    let (ok, stdout, stderr) = gazepilot(&[
        "eval",
        "--dataset",
        MINI,
        "--split",
        "test",
        "--baseline",
        "center",
        "--markdown",
        md.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("Centre") && stdout.contains("Human") && stdout.contains("ScanMatch"),
        "{stdout}"
    );
    let table = std::fs::read_to_string(&md).unwrap();
    assert!(table.starts_with("| Method | ScanMatch ↑"), "{table}");
    assert!(table.contains("| Centre (15 pairs) |"), "{table}");
    assert!(table.contains("| Human (60 pairs) |"), "{table}");
}

#[test]
fn eval_reports_a_missing_split_or_dataset() {
    let (ok, _, stderr) = gazepilot(&[
        "eval",
        "--dataset",
        MINI,
        "--split",
        "nope",
        "--baseline",
        "human",
    ]);
    assert!(!ok && stderr.contains("no split \"nope\""), "{stderr}");
    let (ok, _, stderr) = gazepilot(&["eval", "--dataset", "/nonexistent", "--baseline", "human"]);
    assert!(!ok && stderr.contains("fixations.json"), "{stderr}");
}
