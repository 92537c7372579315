//! The binary prints each cause of an error once.

use std::process::Command;

#[test]
fn predict_on_a_file_that_is_not_a_jpeg_names_the_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let image = dir.path().join("notajpeg.jpg");
    std::fs::write(&image, "not a jpeg at all\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gazepilot"))
        .arg("predict")
        .arg(&image)
        .arg("--out")
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("notajpeg.jpg: cannot read the image"),
        "{stderr}"
    );
    // The JPEG decoder's complaint about the first bytes ("no" = 6E6F).
    assert_eq!(stderr.matches("Illegal start bytes").count(), 1, "{stderr}");
}
