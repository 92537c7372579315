//! Soak: a long patrol flight judged on what a flight computer must not do over time.
//!
//! `gazepilot sim --patrol --seconds N` samples the process's resident memory every
//! [`SAMPLE_EVERY`] of mission time; at the end [`SoakReport::judge`] checks it against the
//! goals: resident memory flat within [`RSS_FLAT`] after the warm-up, no setpoint gap over
//! [`MAX_GAP_MS`] (the runtime's and the simulated PX4's), no hold after the mission started and
//! no offboard loss (the simulator causes neither).

use std::time::Duration;

use serde::Serialize;

/// How often resident memory is sampled, in mission time.
pub const SAMPLE_EVERY: Duration = Duration::from_secs(10);
/// Resident memory after the warm-up may move by this fraction of its smallest value.
pub const RSS_FLAT: f64 = 0.05;
pub const MAX_GAP_MS: f64 = 150.0;
/// The warm-up: a quarter of the flight, at most this long.
pub const MAX_WARM_UP: Duration = Duration::from_secs(120);

/// One sample: mission seconds and resident megabytes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RssSample {
    pub t_s: f64,
    pub rss_mb: f64,
}

/// Samples resident memory on the mission clock.
#[derive(Debug, Default)]
pub struct RssSampler {
    next: Duration,
    samples: Vec<RssSample>,
}

impl RssSampler {
    /// Samples when `t` has reached the next sampling time.
    pub fn at(&mut self, t: Duration) {
        if t < self.next {
            return;
        }
        self.next = t + SAMPLE_EVERY;
        if let Some(bytes) = resident_bytes() {
            self.samples.push(RssSample {
                t_s: t.as_secs_f64(),
                rss_mb: bytes as f64 / 1e6,
            });
        }
    }

    pub fn samples(&self) -> &[RssSample] {
        &self.samples
    }
}

/// This process's resident set, from `/proc/self/statm` (Linux; `None` elsewhere).
fn resident_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    Some(pages * u64::try_from(page).ok()?)
}

/// What the flight did that the soak judges.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SoakFigures {
    pub duration: Duration,
    pub max_setpoint_gap_ms: f64,
    pub max_setpoint_gap_px4_ms: f64,
    pub holds_in_flight: u64,
    pub offboard_losses: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SoakReport {
    pub rss: Vec<RssSample>,
    pub warm_up_s: f64,
    /// (max - min) / min of the samples after the warm-up.
    pub rss_spread: f64,
    pub max_setpoint_gap_ms: f64,
    pub max_setpoint_gap_px4_ms: f64,
    pub holds_in_flight: u64,
    pub offboard_losses: u64,
    /// Every goal missed, in words; empty: passed.
    pub failures: Vec<String>,
}

impl SoakReport {
    pub fn judge(rss: &[RssSample], figures: SoakFigures) -> Self {
        let warm_up = (figures.duration / 4).min(MAX_WARM_UP);
        let settled: Vec<f64> = rss
            .iter()
            .filter(|s| s.t_s >= warm_up.as_secs_f64())
            .map(|s| s.rss_mb)
            .collect();
        let (low, high) = settled
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        let rss_spread = if settled.is_empty() {
            0.0
        } else {
            (high - low) / low
        };
        let mut failures = Vec::new();
        if settled.len() < 2 {
            failures.push(format!(
                "{} memory samples after the {:.0} s warm-up: fly longer (a sample every {} s)",
                settled.len(),
                warm_up.as_secs_f64(),
                SAMPLE_EVERY.as_secs()
            ));
        } else if rss_spread > RSS_FLAT {
            failures.push(format!(
                "resident memory moved {:.1} % after the warm-up ({low:.1} to {high:.1} MB), more \
                 than {:.0} %",
                rss_spread * 100.0,
                RSS_FLAT * 100.0
            ));
        }
        for (whose, gap) in [
            ("the runtime's", figures.max_setpoint_gap_ms),
            ("the simulated PX4's", figures.max_setpoint_gap_px4_ms),
        ] {
            if gap > MAX_GAP_MS {
                failures.push(format!(
                    "{whose} longest setpoint gap was {gap:.0} ms, over {MAX_GAP_MS:.0} ms"
                ));
            }
        }
        if figures.holds_in_flight > 0 {
            failures.push(format!(
                "{} failsafe holds in flight, which the simulator did not cause",
                figures.holds_in_flight
            ));
        }
        if figures.offboard_losses > 0 {
            failures.push(format!(
                "PX4 lost offboard {} times",
                figures.offboard_losses
            ));
        }
        Self {
            rss: rss.to_vec(),
            warm_up_s: warm_up.as_secs_f64(),
            rss_spread,
            max_setpoint_gap_ms: figures.max_setpoint_gap_ms,
            max_setpoint_gap_px4_ms: figures.max_setpoint_gap_px4_ms,
            holds_in_flight: figures.holds_in_flight,
            offboard_losses: figures.offboard_losses,
            failures,
        }
    }

    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(n: usize, mb: impl Fn(usize) -> f64) -> Vec<RssSample> {
        (0..n)
            .map(|i| RssSample {
                t_s: 10.0 * i as f64,
                rss_mb: mb(i),
            })
            .collect()
    }

    fn hour() -> SoakFigures {
        SoakFigures {
            duration: Duration::from_secs(3600),
            max_setpoint_gap_ms: 60.0,
            max_setpoint_gap_px4_ms: 60.0,
            ..SoakFigures::default()
        }
    }

    #[test]
    fn a_flat_hour_passes_and_growth_after_the_warm_up_fails() {
        // Growth during the warm-up (the first 120 s) is allowed.
        let warming = flat(361, |i| {
            if i < 10 {
                100.0 + 10.0 * i as f64
            } else {
                200.0
            }
        });
        let report = SoakReport::judge(&warming, hour());
        assert!(report.passed(), "{:?}", report.failures);
        assert_eq!(report.warm_up_s, 120.0);

        let leaking = flat(361, |i| 200.0 + 0.05 * i as f64);
        let report = SoakReport::judge(&leaking, hour());
        assert!(!report.passed());
        assert!(
            report.failures[0].contains("resident memory moved"),
            "{:?}",
            report.failures
        );
    }

    #[test]
    fn gaps_holds_losses_and_too_few_samples_are_each_named() {
        let figures = SoakFigures {
            duration: Duration::from_secs(120),
            max_setpoint_gap_ms: 151.0,
            max_setpoint_gap_px4_ms: 20.0,
            holds_in_flight: 2,
            offboard_losses: 1,
        };
        let report = SoakReport::judge(&flat(13, |_| 150.0), figures);
        assert_eq!(report.warm_up_s, 30.0);
        assert_eq!(report.failures.len(), 3, "{:?}", report.failures);
        assert!(report.failures[0].contains("runtime's longest setpoint gap was 151 ms"));
        assert!(report.failures[1].contains("2 failsafe holds"));
        assert!(report.failures[2].contains("lost offboard 1 times"));
        let report = SoakReport::judge(&flat(2, |_| 150.0), hour());
        assert!(
            report.failures[0].contains("memory samples after"),
            "{:?}",
            report.failures
        );
    }

    #[test]
    fn this_process_has_a_resident_set() {
        let mut sampler = RssSampler::default();
        sampler.at(Duration::ZERO);
        sampler.at(Duration::from_secs(5));
        sampler.at(Duration::from_secs(10));
        assert_eq!(sampler.samples().len(), 2);
        assert!(sampler.samples()[0].rss_mb > 1.0);
    }
}
