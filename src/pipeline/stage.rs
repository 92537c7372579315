//! The one stage runner of the flight executor: every thread of the pipeline is a stage body
//! run here, which owns its pacing, its scheduling priority, its stop check and its panic
//! capture.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result};

use crate::tick::panic_message;
use crate::time::ClockRef;

/// What a stage body says after one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// The stage has nothing more to do (a camera stream that ended).
    Done,
}

/// How a stage's cycles are spaced.
#[derive(Debug, Clone, Copy)]
pub enum Pace {
    /// The body waits for its own input (a camera, a slot with a timeout).
    SelfPaced,
    /// One cycle per period on the stage's clock; a late cycle restarts the schedule rather
    /// than bursting to catch up.
    Every(Duration),
}

/// Runs `body` on a thread named `name` until `stop` is set or the body is done. A panic ends
/// the stage and is handed to `on_panic` (the pipeline latches it as a failure), never a
/// silent exit.
pub fn spawn_stage(
    name: &'static str,
    clock: ClockRef,
    pace: Pace,
    realtime_priority: u8,
    stop: Arc<AtomicBool>,
    on_panic: impl FnOnce(String) + Send + 'static,
    mut body: impl FnMut() -> Flow + Send + 'static,
) -> Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            crate::sched::request_realtime(name, realtime_priority);
            let mut next = clock.now();
            let run = catch_unwind(AssertUnwindSafe(|| {
                while !stop.load(Ordering::Acquire) {
                    if let Pace::Every(period) = pace {
                        clock.sleep_until(next);
                        next = (next + period).max(clock.now());
                    }
                    if body() == Flow::Done {
                        break;
                    }
                }
            }));
            if let Err(payload) = run {
                on_panic(format!(
                    "the {name} thread panicked: {}",
                    panic_message(&*payload)
                ));
            }
        })
        .with_context(|| format!("cannot start the {name} thread"))
}

/// Logs the 1st, 2nd, 4th, 8th... occurrence of a repeated problem, so a fault that lasts
/// (bad frames while the failsafe holds) cannot flood the log.
#[derive(Debug, Clone, Copy, Default)]
pub struct Throttle {
    count: u64,
}

impl Throttle {
    /// Counts one occurrence; `Some(count)` when it should be logged.
    pub fn hit(&mut self) -> Option<u64> {
        self.count += 1;
        self.count.is_power_of_two().then_some(self.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::ManualClock;
    use std::sync::Mutex;

    #[test]
    fn throttle_logs_powers_of_two() {
        let mut throttle = Throttle::default();
        let logged: Vec<u64> = (0..20).filter_map(|_| throttle.hit()).collect();
        assert_eq!(logged, [1, 2, 4, 8, 16]);
    }

    #[test]
    fn a_stage_runs_until_done_and_reports_a_panic() {
        let stop = Arc::new(AtomicBool::new(false));
        let clock = ManualClock::new(0).shared();
        let mut cycles = 0;
        let done = spawn_stage(
            "counter",
            clock.clone(),
            Pace::Every(Duration::from_secs(1)),
            0,
            stop.clone(),
            |_| {},
            move || {
                cycles += 1;
                if cycles == 5 {
                    Flow::Done
                } else {
                    Flow::Continue
                }
            },
        )
        .unwrap();
        done.join().unwrap();

        let reported = Arc::new(Mutex::new(None));
        let sink = reported.clone();
        let failing = spawn_stage(
            "exploder",
            clock,
            Pace::SelfPaced,
            0,
            stop,
            move |message| *sink.lock().unwrap() = Some(message),
            || panic!("boom"),
        )
        .unwrap();
        failing.join().unwrap();
        let message = reported.lock().unwrap().clone().unwrap();
        assert!(
            message.contains("exploder") && message.contains("boom"),
            "{message}"
        );
    }
}
