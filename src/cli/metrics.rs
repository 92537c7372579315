//! `gazepilot metrics PAIRS.json`: scores scanpath pairs and prints one JSON object per pair.
use anyhow::{bail, Context};
use clap::Args;
use gazepilot::eval::metrics::{score_pair, Fixation, MetricConfig};
use serde_json::Value;
use std::io::{Read, Write};
use std::path::PathBuf;

#[derive(Args)]
pub struct MetricsArgs {
    /// `{"width": W, "height": H, "pairs": [{"a": [[x, y, dur_ms], ...], "b": [...]}]}`, with
    /// a the reference and b the compared scanpath, in pixels; `-` reads standard input.
    /// Prints one line `{"levenshtein", "scanmatch", "hausdorff", "frechet", "dtw", "fastdtw",
    /// "tde"}` per pair, in order.
    pub pairs: PathBuf,
    /// ScanMatch temporal bin in ms: each fixation repeats round(duration / bin) times
    /// (default: no binning, one symbol per fixation).
    #[arg(long, value_name = "MS")]
    pub scanmatch_bin: Option<f64>,
}

pub fn run(args: MetricsArgs) -> anyhow::Result<()> {
    let text = if args.pairs.as_os_str() == "-" {
        let mut text = String::new();
        std::io::stdin()
            .read_to_string(&mut text)
            .context("reading pairs from standard input")?;
        text
    } else {
        std::fs::read_to_string(&args.pairs)
            .with_context(|| format!("reading {}", args.pairs.display()))?
    };
    let lines = score_pairs_json(&text, args.scanmatch_bin)
        .with_context(|| format!("in {}", args.pairs.display()))?;
    let mut out = std::io::stdout().lock();
    for line in lines {
        writeln!(out, "{line}")?;
    }
    Ok(())
}

fn positive(doc: &Value, key: &str) -> anyhow::Result<f64> {
    match doc.get(key) {
        Some(v) => match v.as_f64() {
            Some(n) if n > 0.0 && n.is_finite() => Ok(n),
            _ => bail!("\"{key}\": expected a positive number of pixels, got {v}"),
        },
        None => bail!("\"{key}\": missing; expected the image {key} in pixels"),
    }
}

fn scanpath(value: Option<&Value>, field: &str) -> anyhow::Result<Vec<Fixation>> {
    let Some(value) = value else {
        bail!("{field}: missing; expected [[x, y, dur_ms], ...]");
    };
    let Some(items) = value.as_array() else {
        bail!("{field}: expected a list of [x, y, dur_ms], got {value}");
    };
    if items.is_empty() {
        bail!("{field}: empty scanpath; every metric needs at least one fixation");
    }
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            let numbers: Option<Vec<f64>> = item
                .as_array()
                .map(|a| a.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
                .unwrap_or(None);
            match numbers.as_deref() {
                Some(&[x, y, d]) if x.is_finite() && y.is_finite() => Ok(Fixation::new(x, y, d)),
                Some(&[x, y]) if x.is_finite() && y.is_finite() => Ok(Fixation::at(x, y)),
                _ => bail!("{field}[{i}]: expected [x, y, dur_ms] (or [x, y]) of finite numbers, got {item}"),
            }
        })
        .collect()
}

/// Scores every pair of a PAIRS document; one compact JSON object per pair.
pub fn score_pairs_json(text: &str, scanmatch_bin: Option<f64>) -> anyhow::Result<Vec<String>> {
    let doc: Value = serde_json::from_str(text).context("not valid JSON")?;
    if !doc.is_object() {
        bail!(
            "expected an object {{\"width\", \"height\", \"pairs\"}}, got {}",
            short(&doc)
        );
    }
    let mut cfg = MetricConfig::new(positive(&doc, "width")?, positive(&doc, "height")?);
    if let Some(bin) = scanmatch_bin {
        if !(bin > 0.0 && bin.is_finite()) {
            bail!("--scanmatch-bin: expected a positive number of ms, got {bin}");
        }
        cfg.scanmatch_bin_ms = Some(bin);
    }
    let pairs = match doc.get("pairs") {
        Some(Value::Array(pairs)) => pairs,
        Some(other) => bail!(
            "\"pairs\": expected a list of {{\"a\", \"b\"}}, got {}",
            short(other)
        ),
        None => bail!("\"pairs\": missing; expected a list of {{\"a\": [...], \"b\": [...]}}"),
    };
    pairs
        .iter()
        .enumerate()
        .map(|(i, pair)| {
            let a = scanpath(pair.get("a"), &format!("pairs[{i}].a"))?;
            let b = scanpath(pair.get("b"), &format!("pairs[{i}].b"))?;
            let scores = score_pair(&a, &b, &cfg).with_context(|| format!("pairs[{i}]"))?;
            Ok(serde_json::to_string(&scores)?)
        })
        .collect()
}

fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}...", s.chars().take(60).collect::<String>())
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scores_each_pair_in_order_with_the_issue_keys() {
        let text = r#"{"width": 120, "height": 80, "pairs": [
            {"a": [[5, 5, 100], [15, 5, 100]], "b": [[5, 5, 100], [15, 5, 100]]},
            {"a": [[5, 5, 100]], "b": [[8, 9]]}]}"#;
        let lines = score_pairs_json(text, None).unwrap();
        assert_eq!(lines.len(), 2);
        let first: Value = serde_json::from_str(&lines[0]).unwrap();
        let keys: Vec<&str> = first
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut expected = [
            "levenshtein",
            "scanmatch",
            "hausdorff",
            "frechet",
            "dtw",
            "fastdtw",
            "tde",
        ];
        expected.sort();
        assert_eq!(keys, expected);
        assert_eq!(first["levenshtein"], 0);
        assert_eq!(first["scanmatch"], 1.0);
        let second: Value = serde_json::from_str(&lines[1]).unwrap();
        assert_eq!(second["hausdorff"], 5.0);
    }

    #[test]
    fn bad_input_names_the_field() {
        let err = |text: &str| format!("{:#}", score_pairs_json(text, None).unwrap_err());
        assert!(err(r#"{"height": 1, "pairs": []}"#).contains("\"width\": missing"));
        assert!(err(r#"{"width": -3, "height": 1, "pairs": []}"#)
            .contains("\"width\": expected a positive"));
        assert!(
            err(r#"{"width": 3, "height": 1, "pairs": {}}"#).contains("\"pairs\": expected a list")
        );
        let e = err(
            r#"{"width": 3, "height": 1, "pairs": [{"a": [[1, 1]], "b": [[1, 1], [2, "x", 3]]}]}"#,
        );
        assert!(
            e.contains("pairs[0].b[1]") && e.contains("[2,\"x\",3]"),
            "{e}"
        );
        assert!(
            err(r#"{"width": 3, "height": 1, "pairs": [{"a": []}]}"#).contains("pairs[0].a: empty")
        );
        assert!(
            err(r#"{"width": 3, "height": 1, "pairs": [{"a": [[1,1]]}]}"#)
                .contains("pairs[0].b: missing")
        );
        assert!(err("[1]").contains("expected an object"));
    }
}
