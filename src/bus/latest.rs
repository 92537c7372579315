//! A latest-value hand-off: the producer never blocks, each consumer reads the newest value.
//!
//! The one generic slot of the crate: the pipeline's stages, the MAVLink link, the gimbal's
//! serial thread and the simulator all hand values off through it.
//!
//! Built on one single-slot crossbeam channel per reader (lock-free, no allocation after setup):
//! publishing evicts a value the reader has not taken yet, and a reader keeps the last value it
//! took, so a slow consumer only ever skips stale values and never stalls the producer.

use crossbeam_channel::{Receiver, Sender, TryRecvError, TrySendError};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// A value with the monotonic time it was produced.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stamped<T> {
    pub value: T,
    #[serde(with = "crate::time::stamp")]
    pub at: Instant,
}

/// Locks `mutex`, whether or not a thread panicked while holding it: every value the crate
/// keeps behind a mutex stays usable after a panic mid-update (a port, a counter, a list).
pub fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|e| e.into_inner())
}

/// A new slot with its first reader; make the other readers with [`LatestWriter::reader`]
/// before the writer moves to its thread.
pub fn latest<T: Clone>() -> (LatestWriter<T>, LatestReader<T>) {
    let mut writer = LatestWriter::new();
    let reader = writer.reader();
    (writer, reader)
}

/// The producing end; hand it to the producer thread once all readers are made.
pub struct LatestWriter<T> {
    slots: Vec<(Sender<T>, Receiver<T>)>,
}

/// One consuming end.
pub struct LatestReader<T> {
    slot: Receiver<T>,
    newest: Option<T>,
    updates: u64,
}

impl<T: Clone> Default for LatestWriter<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Clone> LatestWriter<T> {
    pub fn new() -> Self {
        Self { slots: Vec::new() }
    }

    /// A new reader that sees every value published from now on (the newest one, at least).
    pub fn reader(&mut self) -> LatestReader<T> {
        let (sender, receiver) = crossbeam_channel::bounded(1);
        self.slots.push((sender, receiver.clone()));
        LatestReader {
            slot: receiver,
            newest: None,
            updates: 0,
        }
    }

    /// Replaces the value in every reader's slot. Never blocks.
    pub fn publish(&self, value: T) {
        for (sender, evict) in &self.slots {
            let mut pending = value.clone();
            // Bounded loop: each failed send means the slot was full, and we just emptied it.
            // Only a reader racing us can refill it, and readers never put values back.
            loop {
                match sender.try_send(pending) {
                    Ok(()) | Err(TrySendError::Disconnected(_)) => break,
                    Err(TrySendError::Full(back)) => {
                        pending = back;
                        let _ = evict.try_recv();
                    }
                }
            }
        }
    }
}

impl<T> LatestReader<T> {
    /// The newest value published so far, or `None` before the first one.
    pub fn latest(&mut self) -> Option<&T> {
        match self.slot.try_recv() {
            Ok(value) => {
                self.newest = Some(value);
                self.updates += 1;
            }
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => {}
        }
        self.newest.as_ref()
    }

    /// Waits up to `timeout` for a value newer than the one last taken; `None` on timeout
    /// (or when the writer is gone). Never blocks the producer.
    pub fn wait_newer(&mut self, timeout: Duration) -> Option<&T> {
        match self.slot.recv_timeout(timeout) {
            Ok(value) => {
                self.newest = Some(value);
                self.updates += 1;
                self.newest.as_ref()
            }
            Err(_) => None,
        }
    }

    /// How many new values this reader has taken (a skipped value is not counted).
    pub fn updates(&self) -> u64 {
        self.updates
    }
}

impl<T: Copy> LatestReader<T> {
    /// A copy of the newest value.
    pub fn get(&mut self) -> Option<T> {
        self.latest().copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wait_newer_times_out_then_returns_a_value_published_from_another_thread() {
        let mut writer = LatestWriter::new();
        let mut reader = writer.reader();
        assert_eq!(reader.wait_newer(std::time::Duration::from_millis(5)), None);
        let producer = std::thread::spawn(move || writer.publish(7));
        assert_eq!(
            reader
                .wait_newer(std::time::Duration::from_secs(5))
                .copied(),
            Some(7)
        );
        producer.join().unwrap();
        assert_eq!(reader.updates(), 1);
    }

    #[test]
    fn reader_sees_none_then_the_newest_value() {
        let mut writer = LatestWriter::new();
        let mut reader = writer.reader();
        assert_eq!(reader.get(), None);
        writer.publish(1);
        writer.publish(2);
        writer.publish(3);
        assert_eq!(reader.get(), Some(3));
        assert_eq!(reader.get(), Some(3), "a reader keeps the newest value");
        assert_eq!(reader.updates(), 1);
    }

    #[test]
    fn each_reader_gets_its_own_copy() {
        let mut writer = LatestWriter::new();
        let mut a = writer.reader();
        let mut b = writer.reader();
        writer.publish("x".to_string());
        assert_eq!(a.latest().map(String::as_str), Some("x"));
        writer.publish("y".to_string());
        assert_eq!(b.latest().map(String::as_str), Some("y"));
        assert_eq!(a.latest().map(String::as_str), Some("y"));
    }

    #[test]
    fn dropped_reader_does_not_block_the_writer() {
        let mut writer = LatestWriter::new();
        drop(writer.reader());
        let mut live = writer.reader();
        for i in 0..10 {
            writer.publish(i);
        }
        assert_eq!(live.get(), Some(9));
    }

    #[test]
    fn concurrent_reader_only_sees_increasing_values() {
        let mut writer = LatestWriter::new();
        let mut reader = writer.reader();
        let producer = std::thread::spawn(move || {
            for i in 0..20_000u64 {
                writer.publish(i);
            }
        });
        let mut last = None;
        while !producer.is_finished() || last != Some(19_999) {
            if let Some(value) = reader.get() {
                assert!(last.is_none_or(|l| value >= l), "{value} after {last:?}");
                last = Some(value);
            }
        }
        producer.join().unwrap();
    }
}
