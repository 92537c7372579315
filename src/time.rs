//! Time, injected: the one place that reads the wall clock.
//!
//! Every stamp, age, timeout and period in the runtime comes from a [`Clock`] handed in by
//! whoever runs it: [`MonotonicClock`] in flight, [`ManualClock`] in the lock-step simulator,
//! in tests and in replay, where time moves only when the executor says so. Stamps stay
//! `std::time::Instant`, so the pure code (`Failsafe::update`, `OffboardController::update`,
//! `Telemetry::apply`) keeps its signatures; a manual clock's instants are a fixed origin plus
//! the time it was set to.
//!
//! [`Stopwatch`] measures how long work took on the wall clock (latency figures, benchmarks,
//! progress), which no decision may depend on.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

/// A source of "now" for stamps, ages and timeouts.
pub trait Clock: Send + Sync {
    fn now(&self) -> Instant;

    /// The instant this clock counts nanosecond stamps from (frame stamps, recordings).
    fn zero(&self) -> Instant;

    /// Nanoseconds since [`zero`](Self::zero).
    fn now_ns(&self) -> u64 {
        u64::try_from(self.now().saturating_duration_since(self.zero()).as_nanos())
            .unwrap_or(u64::MAX)
    }

    /// The instant a nanosecond stamp of this clock stands for.
    fn instant_of(&self, stamp_ns: u64) -> Instant {
        self.zero() + Duration::from_nanos(stamp_ns)
    }

    /// Waits until `deadline` on this clock. A manual clock never waits (its executor moves
    /// time), so a thread paced by it runs as fast as its inputs come.
    fn sleep_until(&self, deadline: Instant);

    /// Calendar time (since the Unix epoch) at [`zero`](Self::zero).
    fn unix_at_zero(&self) -> Duration;

    /// Calendar time now, moving with this clock: it never steps back when the system clock
    /// is set, which is what MAVLink signing timestamps need.
    fn unix_now(&self) -> Duration {
        self.unix_at_zero() + self.now().saturating_duration_since(self.zero())
    }
}

/// A clock shared between threads.
pub type ClockRef = Arc<dyn Clock>;

/// The system's calendar now: what the kernel stamps received datagrams with. It may be
/// stepped (NTP, a virtual machine resumed), so use it only for the age of such a stamp, read
/// at once, never for a duration between two readings.
pub fn system_calendar() -> SystemTime {
    SystemTime::now()
}

/// The monotonic wall clock: flight. Stamps count from its creation.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    zero: Instant,
    unix_at_zero: Duration,
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl MonotonicClock {
    pub fn new() -> Self {
        Self {
            zero: Instant::now(),
            // A system clock before 1970 is a broken one: start the calendar at the epoch.
            unix_at_zero: SystemTime::now()
                .duration_since(SystemTime::UNIX_EPOCH)
                .unwrap_or_default(),
        }
    }

    pub fn shared() -> ClockRef {
        Arc::new(Self::new())
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Instant {
        Instant::now()
    }

    fn zero(&self) -> Instant {
        self.zero
    }

    fn sleep_until(&self, deadline: Instant) {
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
    }

    fn unix_at_zero(&self) -> Duration {
        self.unix_at_zero
    }
}

/// A clock that moves only when told: simulation, tests, replay. Clones share one time.
#[derive(Debug, Clone)]
pub struct ManualClock {
    zero: Instant,
    now_ns: Arc<AtomicU64>,
}

impl ManualClock {
    /// A clock at `start_ns` nanoseconds past its zero.
    pub fn new(start_ns: u64) -> Self {
        Self {
            zero: Instant::now(),
            now_ns: Arc::new(AtomicU64::new(start_ns)),
        }
    }

    /// This clock as a [`ClockRef`] (sharing its time).
    pub fn shared(&self) -> ClockRef {
        Arc::new(self.clone())
    }

    /// Time since the clock's zero.
    pub fn elapsed(&self) -> Duration {
        Duration::from_nanos(self.now_ns.load(Ordering::Acquire))
    }

    pub fn set_ns(&self, now_ns: u64) {
        self.now_ns.store(now_ns, Ordering::Release);
    }

    pub fn set(&self, since_zero: Duration) {
        self.set_ns(u64::try_from(since_zero.as_nanos()).unwrap_or(u64::MAX));
    }

    pub fn advance(&self, by: Duration) {
        let by = u64::try_from(by.as_nanos()).unwrap_or(u64::MAX);
        self.now_ns.fetch_add(by, Ordering::AcqRel);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Instant {
        self.zero + self.elapsed()
    }

    fn zero(&self) -> Instant {
        self.zero
    }

    fn sleep_until(&self, _deadline: Instant) {}

    fn unix_at_zero(&self) -> Duration {
        MANUAL_UNIX_AT_ZERO
    }
}

/// A manual clock's calendar starts at 2026-01-01T00:00:00Z, so its runs repeat exactly.
pub const MANUAL_UNIX_AT_ZERO: Duration = Duration::from_secs(1_767_225_600);

/// Wall-clock time spent on a piece of work, for latency figures only.
#[derive(Debug, Clone, Copy)]
pub struct Stopwatch(Instant);

impl Stopwatch {
    pub fn start() -> Self {
        Self(Instant::now())
    }

    pub fn elapsed(&self) -> Duration {
        self.0.elapsed()
    }

    pub fn elapsed_ms(&self) -> f64 {
        self.elapsed().as_secs_f64() * 1e3
    }
}

/// Instants in recordings: written as nanoseconds since a clock's zero, read back onto another.
///
/// An `Instant` has no meaning outside its process, so a recorded stamp is an offset from the
/// recording clock's [`Clock::zero`], and replay maps it onto its own clock's zero. Offsets are
/// integers, so every difference between two stamps survives the trip exactly. The zero is
/// set for the duration of one (de)serialisation with [`stamp::with_zero`]; use the module in
/// `#[serde(with = "crate::time::stamp")]` (and [`stamp::option`] for `Option<Instant>`).
pub mod stamp {
    use std::cell::Cell;
    use std::time::{Duration, Instant};

    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    thread_local! {
        static ZERO: Cell<Option<Instant>> = const { Cell::new(None) };
    }

    /// Runs `f` with `zero` as the origin of the stamps it writes or reads.
    pub fn with_zero<T>(zero: Instant, f: impl FnOnce() -> T) -> T {
        let previous = ZERO.with(|z| z.replace(Some(zero)));
        let result = f();
        ZERO.with(|z| z.set(previous));
        result
    }

    fn zero<E: std::fmt::Display>(make: impl FnOnce(&'static str) -> E) -> Result<Instant, E> {
        ZERO.with(Cell::get)
            .ok_or_else(|| make("a recorded stamp needs time::stamp::with_zero around it"))
    }

    pub fn serialize<S: Serializer>(at: &Instant, s: S) -> Result<S::Ok, S::Error> {
        let zero = zero(serde::ser::Error::custom)?;
        let ns = u64::try_from(at.saturating_duration_since(zero).as_nanos()).unwrap_or(u64::MAX);
        ns.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Instant, D::Error> {
        let zero = zero(serde::de::Error::custom)?;
        Ok(zero + Duration::from_nanos(u64::deserialize(d)?))
    }

    pub mod option {
        use super::*;

        pub fn serialize<S: Serializer>(at: &Option<Instant>, s: S) -> Result<S::Ok, S::Error> {
            at.map(Wrapped).serialize(s)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Instant>, D::Error> {
            Ok(Option::<Wrapped>::deserialize(d)?.map(|w| w.0))
        }

        #[derive(Serialize, Deserialize)]
        struct Wrapped(#[serde(with = "super")] Instant);
    }
}

/// An arbitrary instant for unit tests that need an origin and no clock.
#[cfg(test)]
pub fn test_instant() -> Instant {
    Instant::now()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorded_stamps_keep_their_differences_on_another_zero() {
        #[derive(serde::Serialize, serde::Deserialize)]
        struct Stamps {
            #[serde(with = "stamp")]
            at: Instant,
            #[serde(with = "stamp::option")]
            seen: Option<Instant>,
        }
        let zero = test_instant();
        let stamps = Stamps {
            at: zero + Duration::from_nanos(1_234_567_891),
            seen: Some(zero + Duration::from_nanos(7)),
        };
        let text = stamp::with_zero(zero, || serde_json::to_string(&stamps)).unwrap();
        assert_eq!(text, r#"{"at":1234567891,"seen":7}"#);
        let other = zero + Duration::from_secs(100);
        let back: Stamps = stamp::with_zero(other, || serde_json::from_str(&text)).unwrap();
        assert_eq!(back.at - other, Duration::from_nanos(1_234_567_891));
        assert_eq!(
            back.at - back.seen.unwrap(),
            stamps.at - stamps.seen.unwrap()
        );
        let none: Stamps =
            stamp::with_zero(other, || serde_json::from_str(r#"{"at":0,"seen":null}"#)).unwrap();
        assert_eq!(none.seen, None);
        let unset = serde_json::to_string(&stamps).unwrap_err().to_string();
        assert!(unset.contains("with_zero"), "{unset}");
    }

    #[test]
    fn manual_clock_moves_only_when_told_and_clones_share_it() {
        let clock = ManualClock::new(10);
        let other = clock.shared();
        let t0 = other.now();
        assert_eq!(other.now(), t0);
        clock.advance(Duration::from_micros(3));
        assert_eq!(other.now_ns(), 3_010);
        assert_eq!(other.now() - t0, Duration::from_micros(3));
        clock.set_ns(5);
        assert_eq!(other.now_ns(), 5);
        assert_eq!(
            other.instant_of(2_000_000) - other.instant_of(0),
            Duration::from_millis(2)
        );
        // Sleeping on a manual clock returns at once: the executor moves time.
        other.sleep_until(t0 + Duration::from_secs(3600));
        // Its calendar moves with it, from a fixed start.
        assert_eq!(
            other.unix_now(),
            MANUAL_UNIX_AT_ZERO + Duration::from_nanos(5)
        );
    }

    #[test]
    fn monotonic_clock_calendar_starts_at_the_system_time_and_moves_with_it() {
        let before = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap();
        let clock = MonotonicClock::new();
        let (first, second) = (clock.unix_now(), clock.unix_now());
        assert!(
            second >= first && first >= before,
            "{before:?} {first:?} {second:?}"
        );
        assert!(first - before < Duration::from_secs(5));
    }

    #[test]
    fn monotonic_clock_counts_stamps_from_its_creation() {
        let clock = MonotonicClock::new();
        let (a, b) = (clock.now_ns(), clock.now_ns());
        assert!(b >= a);
        assert_eq!(
            clock
                .instant_of(2_000_000)
                .duration_since(clock.instant_of(0)),
            Duration::from_millis(2)
        );
    }

    /// Nothing outside this module reads the wall clock: every stamp, age and timeout goes
    /// through an injected [`Clock`], and wall-clock work timing through [`Stopwatch`].
    #[test]
    fn nothing_outside_time_reads_the_wall_clock() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut offenders = Vec::new();
        let mut stack = vec![root.join("src")];
        while let Some(dir) = stack.pop() {
            let Ok(entries) = std::fs::read_dir(&dir) else {
                continue;
            };
            for entry in entries.flatten() {
                let path = entry.path();
                if path.is_dir() {
                    stack.push(path);
                } else if path.extension().is_some_and(|e| e == "rs")
                    && path != root.join("src/time.rs")
                {
                    let text = std::fs::read_to_string(&path).unwrap();
                    for (n, line) in text.lines().enumerate() {
                        if line.contains("Instant::now()") || line.contains("SystemTime::now()") {
                            offenders.push(format!("{}:{}", path.display(), n + 1));
                        }
                    }
                }
            }
        }
        assert!(
            offenders.is_empty(),
            "read the time through crate::time: {offenders:?}"
        );
    }
}
