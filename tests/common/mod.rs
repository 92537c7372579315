//! What the tests that talk to independent Python peers share: the peers' Python.
//!
//! `GAZEPILOT_PYTHON`, else `.venv-peers/bin/python` (made, or brought up to date, from
//! `tests/peers/requirements.txt`), else `python3`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Every module the peers import: a venv that lacks one is updated from the requirements.
const PEER_MODULES: &str = "import pymavlink, mcap, mcap_protobuf, websockets";

pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The peers' Python, found (or its venv made) once for all the tests, which run in parallel.
pub fn python() -> PathBuf {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(find_python).clone()
}

fn find_python() -> PathBuf {
    if let Some(python) = std::env::var_os("GAZEPILOT_PYTHON") {
        return python.into();
    }
    let venv = repo().join(".venv-peers/bin/python");
    if !venv.exists() || !imports(&venv, PEER_MODULES) {
        bootstrap_peer_venv();
    }
    if venv.exists() {
        venv
    } else {
        "python3".into()
    }
}

fn imports(python: &Path, statement: &str) -> bool {
    Command::new(python)
        .args(["-c", statement])
        .output()
        .is_ok_and(|out| out.status.success())
}

/// A fresh clone has no `.venv-peers` and an older one may lack a newer peer's packages: make
/// or update it from the pinned requirements, so that `cargo test --release` works on a
/// machine with only Rust, Python and pip.
fn bootstrap_peer_venv() {
    let run = |program: &str, args: &[&str]| {
        Command::new(program)
            .args(args)
            .current_dir(repo())
            .status()
            .is_ok_and(|s| s.success())
    };
    let fresh = !repo().join(".venv-peers/bin/python").exists();
    let made = (!fresh || run("python3", &["-m", "venv", ".venv-peers"]))
        && run(
            ".venv-peers/bin/pip",
            &["install", "--quiet", "-r", "tests/peers/requirements.txt"],
        );
    if !made && fresh {
        // Leave no half-made venv behind: the next run tries again from scratch.
        let _ = std::fs::remove_dir_all(repo().join(".venv-peers"));
    }
}

/// Fails the test with the install command when `python` cannot import `module`.
pub fn require_module(python: &Path, module: &str) {
    let probe = Command::new(python)
        .args(["-c", &format!("import {module}")])
        .output();
    let ok = probe.as_ref().is_ok_and(|out| out.status.success());
    assert!(
        ok,
        "{module} is not importable by {python:?} ({}).\nInstall the test peers' dependencies \
         with:\n  python3 -m venv .venv-peers && .venv-peers/bin/pip install -r \
         tests/peers/requirements.txt\nor set GAZEPILOT_PYTHON to a Python that has them.",
        match &probe {
            Ok(out) => String::from_utf8_lossy(&out.stderr).trim().to_string(),
            Err(e) => e.to_string(),
        }
    );
}
