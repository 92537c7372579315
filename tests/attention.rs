//! GazeLNN in Rust against the recipe: the embedded model reproduces the PyTorch/onnxruntime
//! reference maps, and `gazepilot predict` behaves on good and bad input.

use gazepilot::attention::{
    embedded_manifest, AttentionConfig, GazeLnn, ModelSource, Precision, Scanpath,
};
use std::path::{Path, PathBuf};
use std::process::Command;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/gazelnn-parity")
}

/// The input the recipe's export wrote the reference for (gazelnn/export.py: synthetic_image).
fn synthetic_input(width: usize, height: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(3 * width * height);
    for c in 0..3 {
        for y in 0..height {
            for x in 0..width {
                let arg = 0.05 * x as f64 + 0.09 * y as f64 + 1.3 * c as f64;
                v.push((2.0 * arg.sin()) as f32);
            }
        }
    }
    v
}

#[test]
fn embedded_model_matches_the_recipe_reference() {
    let header: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("reference.json")).unwrap())
            .unwrap();
    let manifest: serde_json::Value = serde_json::from_str(embedded_manifest()).unwrap();
    assert_eq!(
        header["model_sha256"], manifest["files"],
        "the parity fixture was written for another model: re-export with --parity"
    );
    assert_eq!(
        header["first_dt"], 0.0,
        "the fixture predates the first step's dt = 0: re-write it with export --parity-only"
    );
    let raw = std::fs::read(fixtures().join("reference.f32")).unwrap();
    let reference: Vec<f32> = raw
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();

    // The recipe records the plain argmax of each map: no inhibition of return here.
    let plain = AttentionConfig {
        inhibition_radius: 0.0,
        ..AttentionConfig::default()
    };
    let mut model = GazeLnn::load(&ModelSource::Embedded, plain).unwrap();
    let meta = model.meta().clone();
    let cells = meta.map_width * meta.map_height;
    assert_eq!(reference.len(), cells * (1 + meta.steps));
    model
        .predict_normalised(
            &synthetic_input(meta.input_width, meta.input_height),
            meta.input_width as u32,
            meta.input_height as u32,
        )
        .unwrap();
    let mut maps = Vec::new();
    let features = model
        .run_maps(|_, map| maps.extend_from_slice(map))
        .unwrap();
    let feature_err = largest_difference(&features, &reference[..cells]);
    let map_err = largest_difference(&maps, &reference[cells..]);
    assert!(feature_err < 1e-4, "features differ by {feature_err}");
    assert!(map_err < 1e-4, "maps differ by {map_err}");

    // The fixations are the argmax cells the recipe recorded, in input pixels.
    let scanpath = model
        .predict_normalised(
            &synthetic_input(meta.input_width, meta.input_height),
            meta.input_width as u32,
            meta.input_height as u32,
        )
        .unwrap();
    let expected = header["argmax_cells"].as_array().unwrap();
    for (fix, cell) in scanpath.fixations.iter().zip(expected) {
        let (row, col) = (
            cell[0].as_f64().unwrap() as f32,
            cell[1].as_f64().unwrap() as f32,
        );
        let cell_px = meta.input_width as f32 / meta.map_width as f32;
        assert!(
            (fix[0] - (col + 0.5) * cell_px).abs() < 1e-3,
            "{fix:?} vs cell {cell}"
        );
        assert!(
            (fix[1] - (row + 0.5) * cell_px).abs() < 1e-3,
            "{fix:?} vs cell {cell}"
        );
    }
}

#[test]
fn predictions_are_in_image_pixels_and_repeatable() {
    let mut model = GazeLnn::load(&ModelSource::Embedded, AttentionConfig::default()).unwrap();
    let image =
        image::open(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/osie-samples/1005.jpg"))
            .unwrap()
            .to_rgb8();
    let first = model.predict(&image).unwrap().clone();
    assert_eq!(first.fixations.len(), 8);
    // Inhibition of return (on by default) keeps each fixation away from the latest ones.
    let radius_px = model.config().inhibition_radius * 800.0 / model.meta().map_width as f32;
    let memory = model.config().inhibition_memory;
    for (i, a) in first.fixations.iter().enumerate() {
        for b in first.fixations[..i].iter().rev().take(memory) {
            assert!(
                (a[0] - b[0]).hypot(a[1] - b[1]) >= radius_px - 1e-3,
                "{a:?} near {b:?}"
            );
        }
    }
    for &[x, y] in &first.fixations {
        assert!(
            (0.0..800.0).contains(&x) && (0.0..600.0).contains(&y),
            "{x} {y}"
        );
    }
    // Running again (state reset between frames) gives the same scanpath.
    assert_eq!(model.predict(&image).unwrap(), &first);
    let mut heat = vec![0.0; 96 * 54];
    first.heatmap_into(96, 54, 0.05, &mut heat);
    let peak = heat.iter().copied().fold(0.0, f32::max);
    assert!((peak - 1.0).abs() < 1e-6);
}

/// The scanpaths of sample images under `config`, and every map each frame's steps gave.
fn sample_predictions(config: AttentionConfig, names: &[&str]) -> (Vec<Scanpath>, Vec<f32>) {
    let samples = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/osie-samples");
    let mut model = GazeLnn::load(&ModelSource::Embedded, config).unwrap();
    let mut scanpaths = Vec::new();
    let mut maps = Vec::new();
    for name in names {
        let image = image::open(samples.join(name)).unwrap().to_rgb8();
        scanpaths.push(model.predict(&image).unwrap().clone());
        model
            .run_maps(|_, map| maps.extend_from_slice(map))
            .unwrap();
    }
    (scanpaths, maps)
}

fn largest_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
}

#[test]
fn a_thread_pool_predicts_what_one_thread_predicts() {
    let with_threads = |threads| AttentionConfig {
        threads,
        ..AttentionConfig::default()
    };
    let (one, one_maps) = sample_predictions(with_threads(1), &["1005.jpg"]);
    let (pool, pool_maps) = sample_predictions(with_threads(2), &["1005.jpg"]);
    assert_eq!(one, pool);
    // Splitting a product over threads may reorder its sums, never change what it computes.
    let largest = largest_difference(&one_maps, &pool_maps);
    assert!(largest < 1e-5, "maps differ by {largest}");
}

/// The step in f16 (tract's fp16 kernels on aarch64, emulated elsewhere) keeps the scanpaths of
/// the sample images within a map cell of the f32 step's and its maps near them.
#[test]
fn an_f16_step_keeps_the_f32_scanpaths() {
    let images = ["1005.jpg", "1010.jpg", "1012.jpg"];
    let in_precision = |step_precision| AttentionConfig {
        step_precision,
        ..AttentionConfig::default()
    };
    let (full, full_maps) = sample_predictions(in_precision(Precision::F32), &images);
    let (half, half_maps) = sample_predictions(in_precision(Precision::F16), &images);
    // A cell of the 48x32 map, in the 800x600 images' pixels. Where two peaks of a map are
    // nearly equal, f16's rounding may pick the other one, and the fixations after it follow
    // (the decoder inhibits what it fixated), so most fixations, not all, must agree.
    let cell = [800.0 / 48.0, 600.0 / 32.0];
    let pairs: Vec<_> = full
        .iter()
        .zip(&half)
        .flat_map(|(a, b)| a.fixations.iter().zip(&b.fixations))
        .collect();
    assert_eq!(pairs.len(), 24);
    let within = pairs
        .iter()
        .filter(|(p, q)| (p[0] - q[0]).abs() <= cell[0] && (p[1] - q[1]).abs() <= cell[1])
        .count();
    // On the committed model 23 of 24 agree (1012.jpg's third fixation takes the other peak).
    assert!(
        within >= 20,
        "{within} of 24 fixations within a map cell of f32's"
    );
    let peak = full_maps.iter().cloned().fold(0.0, f32::max);
    let largest = largest_difference(&full_maps, &half_maps);
    assert!(largest > 0.0, "the f16 step computed in f32");
    assert!(
        largest < 0.01 * peak,
        "maps differ by {largest} (peak {peak})"
    );
}

fn gazepilot(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_gazepilot"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

#[test]
fn predict_writes_pngs_and_json_lines() {
    let out = tempfile::tempdir().unwrap();
    let result = gazepilot(&[
        "predict",
        "assets/osie-samples/1005.jpg",
        "assets/osie-samples/1010.jpg",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(
        result.status.success(),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    let stdout = String::from_utf8(result.stdout).unwrap();
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0]["image"], "assets/osie-samples/1005.jpg");
    assert_eq!(lines[0]["fixations"].as_array().unwrap().len(), 8);
    assert_eq!(
        (&lines[0]["width"], &lines[0]["height"]),
        (&800.into(), &600.into())
    );
    let png = image::open(out.path().join("1010.scanpath.png")).unwrap();
    assert_eq!((png.width(), png.height()), (800, 600));
}

#[test]
fn predict_reports_unreadable_images_and_keeps_the_good_ones() {
    let out = tempfile::tempdir().unwrap();
    let bogus = out.path().join("not-an-image.jpg");
    std::fs::write(&bogus, b"this is text").unwrap();
    let result = gazepilot(&[
        "predict",
        bogus.to_str().unwrap(),
        "assets/osie-samples/1012.jpg",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(!result.status.success());
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("not-an-image.jpg") && stderr.contains("cannot read"),
        "{stderr}"
    );
    assert_eq!(String::from_utf8_lossy(&result.stdout).lines().count(), 1);
    assert!(out.path().join("1012.scanpath.png").exists());
}

#[test]
fn missing_or_mismatched_model_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let result = gazepilot(&[
        "predict",
        "assets/osie-samples/1005.jpg",
        "--model",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!result.status.success());
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("encoder.onnx"), "{stderr}");

    // The step graph in the encoder's place: the role check names the file and the value.
    let export = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gazelnn/export");
    std::fs::copy(export.join("step.onnx"), dir.path().join("encoder.onnx")).unwrap();
    std::fs::copy(export.join("step.onnx"), dir.path().join("step.onnx")).unwrap();
    let err = GazeLnn::load(
        &ModelSource::Dir(dir.path().into()),
        AttentionConfig::default(),
    )
    .err()
    .expect("a step graph is no encoder");
    let text = err.to_string();
    assert!(
        text.contains("encoder.onnx") && text.contains("role"),
        "{text}"
    );
}

#[test]
fn version_names_the_commit_the_target_and_the_embedded_graphs() {
    let out = gazepilot(&["--version"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let first = text.lines().next().unwrap_or_default();
    assert!(first.starts_with(concat!(
        "gazepilot ",
        env!("CARGO_PKG_VERSION"),
        " (commit "
    )));
    assert!(first.contains(std::env::consts::ARCH), "{first}");
    for (name, sha) in gazepilot::attention::embedded_sha256() {
        assert!(text.contains(&format!("{name} sha256 {sha}")), "{text}");
    }
}
