//! The CPU features this build was compiled for, checked against the CPU it runs on.
//!
//! `.cargo/config.toml` builds x86-64 for x86-64-v3 (AVX2, FMA and their kin), so code
//! anywhere in the binary may use them; a CPU without them would stop on an illegal
//! instruction wherever the first one happens to be. `main` checks first and names what is
//! missing.

/// The x86-64-v2 and -v3 features beyond the x86-64 baseline, as `target_feature` names them.
const X86_64_V3: [&str; 15] = [
    "avx",
    "avx2",
    "bmi1",
    "bmi2",
    "cmpxchg16b",
    "f16c",
    "fma",
    "lzcnt",
    "movbe",
    "popcnt",
    "sse3",
    "sse4.1",
    "sse4.2",
    "ssse3",
    "xsave",
];

/// Whether this build was compiled to use `feature`.
// Which arms are true depends on the build's flags, so no `matches!` of some of them.
#[allow(clippy::match_like_matches_macro)]
fn compiled(feature: &str) -> bool {
    match feature {
        "avx" => cfg!(target_feature = "avx"),
        "avx2" => cfg!(target_feature = "avx2"),
        "bmi1" => cfg!(target_feature = "bmi1"),
        "bmi2" => cfg!(target_feature = "bmi2"),
        "cmpxchg16b" => cfg!(target_feature = "cmpxchg16b"),
        "f16c" => cfg!(target_feature = "f16c"),
        "fma" => cfg!(target_feature = "fma"),
        "lzcnt" => cfg!(target_feature = "lzcnt"),
        "movbe" => cfg!(target_feature = "movbe"),
        "popcnt" => cfg!(target_feature = "popcnt"),
        "sse3" => cfg!(target_feature = "sse3"),
        "sse4.1" => cfg!(target_feature = "sse4.1"),
        "sse4.2" => cfg!(target_feature = "sse4.2"),
        "ssse3" => cfg!(target_feature = "ssse3"),
        "xsave" => cfg!(target_feature = "xsave"),
        _ => false,
    }
}

/// Whether the CPU running this has `feature`.
#[cfg(target_arch = "x86_64")]
fn detected(feature: &str) -> bool {
    use std::arch::is_x86_feature_detected as has;
    match feature {
        "avx" => has!("avx"),
        "avx2" => has!("avx2"),
        "bmi1" => has!("bmi1"),
        "bmi2" => has!("bmi2"),
        "cmpxchg16b" => has!("cmpxchg16b"),
        "f16c" => has!("f16c"),
        "fma" => has!("fma"),
        "lzcnt" => has!("lzcnt"),
        "movbe" => has!("movbe"),
        "popcnt" => has!("popcnt"),
        "sse3" => has!("sse3"),
        "sse4.1" => has!("sse4.1"),
        "sse4.2" => has!("sse4.2"),
        "ssse3" => has!("ssse3"),
        "xsave" => has!("xsave"),
        _ => false,
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detected(_feature: &str) -> bool {
    true
}

/// The features of `features` compiled in that the CPU lacks.
fn missing(
    features: &[&'static str],
    compiled: impl Fn(&str) -> bool,
    detected: impl Fn(&str) -> bool,
) -> Vec<&'static str> {
    features
        .iter()
        .copied()
        .filter(|&f| compiled(f) && !detected(f))
        .collect()
}

/// Why this binary cannot run on this CPU, naming the features it lacks and how to build one
/// that can.
fn refusal(missing: &[&str]) -> String {
    format!(
        "this gazepilot was built for x86-64-v3 CPUs (AVX2, FMA; .cargo/config.toml) and this \
         CPU lacks {}; build one for it with RUSTFLAGS=\"-C target-cpu=native\" cargo build \
         --release",
        missing.join(", ")
    )
}

/// Ok on a CPU that has every feature this build uses; else the refusal to print.
pub fn check() -> Result<(), String> {
    match missing(&X86_64_V3, compiled, detected).as_slice() {
        [] => Ok(()),
        lacking => Err(refusal(lacking)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_without_a_compiled_feature_is_refused_by_name() {
        let lacking = missing(&X86_64_V3, |_| true, |f| f != "avx2" && f != "fma");
        assert_eq!(lacking, ["avx2", "fma"]);
        let message = refusal(&lacking);
        assert!(message.contains("lacks avx2, fma"), "{message}");
        assert!(message.contains("target-cpu=native"), "{message}");
    }

    #[test]
    fn features_not_compiled_in_are_not_asked_of_the_cpu() {
        assert!(missing(&X86_64_V3, |f| f == "avx", |f| f == "avx").is_empty());
        assert_eq!(missing(&X86_64_V3, |f| f == "avx", |_| false), ["avx"]);
    }

    #[test]
    fn the_cpu_running_the_tests_runs_this_build() {
        // The tests were compiled like the binary: a CPU that reached this line has what
        // they use, so the check must agree.
        assert_eq!(check(), Ok(()));
    }
}
