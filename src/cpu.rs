//! The CPU features this build was compiled for, checked against the CPU it runs on.
//!
//! `.cargo/config.toml` builds x86-64 for x86-64-v3 (AVX2, FMA and their kin), so code
//! anywhere in the binary may use them; a CPU without them would stop on an illegal
//! instruction wherever the first one happens to be. `main` checks first and names what is
//! missing.

/// The feature list, and the two questions asked of each feature, from one list of names:
/// `cfg!` and `is_x86_feature_detected!` take only literals.
macro_rules! features {
    ($($feature:tt),* $(,)?) => {
        /// The x86-64-v2 and -v3 features beyond the x86-64 baseline, as `target_feature`
        /// names them.
        const X86_64_V3: &[&str] = &[$($feature),*];

        /// Whether this build was compiled to use `feature`.
        // Which arms are true depends on the build's flags, so no `matches!` of some of them.
        #[allow(clippy::match_like_matches_macro)]
        fn compiled(feature: &str) -> bool {
            match feature {
                $($feature => cfg!(target_feature = $feature),)*
                _ => false,
            }
        }

        /// Whether the CPU running this has `feature`.
        #[cfg(target_arch = "x86_64")]
        fn detected(feature: &str) -> bool {
            match feature {
                $($feature => std::arch::is_x86_feature_detected!($feature),)*
                _ => false,
            }
        }
    };
}

features!(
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
);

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
    match missing(X86_64_V3, compiled, detected).as_slice() {
        [] => Ok(()),
        lacking => Err(refusal(lacking)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_without_a_compiled_feature_is_refused_by_name() {
        let lacking = missing(X86_64_V3, |_| true, |f| f != "avx2" && f != "fma");
        assert_eq!(lacking, ["avx2", "fma"]);
        let message = refusal(&lacking);
        assert!(message.contains("lacks avx2, fma"), "{message}");
        assert!(message.contains("target-cpu=native"), "{message}");
    }

    #[test]
    fn features_not_compiled_in_are_not_asked_of_the_cpu() {
        assert!(missing(X86_64_V3, |f| f == "avx", |f| f == "avx").is_empty());
        assert_eq!(missing(X86_64_V3, |f| f == "avx", |_| false), ["avx"]);
    }

    #[test]
    fn the_cpu_running_the_tests_runs_this_build() {
        // The tests were compiled like the binary: a CPU that reached this line has what
        // they use, so the check must agree.
        assert_eq!(check(), Ok(()));
    }
}
