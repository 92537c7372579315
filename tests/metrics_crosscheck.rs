//! The Rust metrics against independent public implementations (fastdtw, scipy, GazeParser's
//! ScanMatch, Levenshtein, similaritymeasures, Fahimi & Bruce's TDE) on fixed OSIE pairs; the
//! fixture is written by tools/metrics-crosscheck/crosscheck.py and needs no Python here.

use gazepilot::eval::metrics::{score_pair, Fixation, MetricConfig};
use serde_json::Value;

fn fixations(v: &Value) -> Vec<Fixation> {
    v.as_array()
        .expect("a scanpath is a list")
        .iter()
        .map(|f| {
            let n: Vec<f64> = f
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            Fixation::new(n[0], n[1], n[2])
        })
        .collect()
}

#[test]
fn metrics_match_independent_implementations_on_osie_pairs() {
    let text = include_str!("fixtures/metrics/osie_crosscheck.json");
    let fixture: Value = serde_json::from_str(text).unwrap();
    let plain = MetricConfig::new(
        fixture["width"].as_f64().unwrap(),
        fixture["height"].as_f64().unwrap(),
    );
    let binned = MetricConfig {
        scanmatch_bin_ms: Some(50.0),
        ..plain
    };
    let pairs = fixture["pairs"].as_array().unwrap();
    assert!(pairs.len() >= 20, "the fixture holds {} pairs", pairs.len());
    let mut fastdtw_departures = 0;
    for (i, pair) in pairs.iter().enumerate() {
        let (a, b) = (fixations(&pair["a"]), fixations(&pair["b"]));
        let expected = &pair["expected"];
        let got = score_pair(&a, &b, &plain).unwrap();
        let check = |name: &str, value: f64| {
            let want = expected[name].as_f64().unwrap();
            let tolerance = 1e-9 * want.abs().max(1.0);
            assert!(
                (value - want).abs() <= tolerance,
                "pair {i} ({}): {name} = {value}, the reference says {want}",
                pair["image"]
            );
        };
        check("levenshtein", f64::from(got.levenshtein));
        check("scanmatch", got.scanmatch);
        check("hausdorff", got.hausdorff);
        check("frechet", got.frechet);
        check("dtw", got.dtw);
        check("fastdtw", got.fastdtw);
        check("tde", got.tde);
        check(
            "scanmatch_bin50",
            score_pair(&a, &b, &binned).unwrap().scanmatch,
        );
        if got.fastdtw > got.dtw + 1e-6 {
            fastdtw_departures += 1;
        }
    }
    // The fixture must exercise FastDTW's approximation, not only its exact base case.
    assert!(fastdtw_departures >= 1);
}
