//! A latest-value hand-off between threads: the producer never blocks, every reader sees the
//! newest value, and a slow reader simply skips values it was too late for.
//!
//! Built on crossbeam's bounded(1) channels, one per reader (so several readers can each see
//! the same value): publishing is a `try_send` that replaces a value nobody took yet. No lock
//! is shared between producer and readers; in the steady state nothing allocates.

use std::sync::{Arc, Weak};
use std::time::Instant;

use crossbeam_channel::{Receiver, Sender, TryRecvError, TrySendError};

/// A value with the monotonic time it was produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    pub value: T,
    pub at: Instant,
}

impl<T> Stamped<T> {
    pub fn now(value: T) -> Self {
        Self {
            value,
            at: Instant::now(),
        }
    }

    /// How old the value is at `now`; zero if `now` is earlier than the stamp.
    pub fn age_at(&self, now: Instant) -> std::time::Duration {
        now.saturating_duration_since(self.at)
    }
}

/// One reader's mailbox as the publisher sees it. The `alive` token tells it when the reader
/// is gone (the publisher holds a receiver clone, so the channel alone never disconnects).
struct Outlet<T> {
    tx: Sender<T>,
    drain: Receiver<T>,
    alive: Weak<()>,
}

type Registration<T> = Outlet<T>;

/// The writing end. Single producer: it is not `Clone`.
pub struct Publisher<T> {
    outlets: Vec<Outlet<T>>,
    registrations: Receiver<Registration<T>>,
    register: Sender<Registration<T>>,
}

/// A reading end. Cloning makes an independent reader that starts from this one's value.
pub struct Subscriber<T> {
    rx: Receiver<T>,
    newest: Option<T>,
    register: Sender<Registration<T>>,
    _alive: Arc<()>,
}

/// A new slot with one subscriber; more come from [`Publisher::subscribe`] or by cloning.
pub fn latest<T: Clone + Send>() -> (Publisher<T>, Subscriber<T>) {
    let (register, registrations) = crossbeam_channel::unbounded();
    let mut publisher = Publisher {
        outlets: Vec::new(),
        registrations,
        register,
    };
    let subscriber = publisher.subscribe();
    (publisher, subscriber)
}

fn new_mailbox<T>(
    register: Sender<Registration<T>>,
    newest: Option<T>,
) -> (Registration<T>, Subscriber<T>) {
    let (tx, rx) = crossbeam_channel::bounded(1);
    let alive = Arc::new(());
    let outlet = Outlet {
        tx,
        drain: rx.clone(),
        alive: Arc::downgrade(&alive),
    };
    let subscriber = Subscriber {
        rx,
        newest,
        register,
        _alive: alive,
    };
    (outlet, subscriber)
}

impl<T: Clone + Send> Publisher<T> {
    /// A new reader that sees values published from now on.
    pub fn subscribe(&mut self) -> Subscriber<T> {
        let (outlet, subscriber) = new_mailbox(self.register.clone(), None);
        self.outlets.push(outlet);
        subscriber
    }

    /// Publishes a value to every reader, replacing any value a reader has not taken yet.
    /// Never blocks.
    pub fn publish(&mut self, value: T) {
        // Readers cloned on other threads register through the channel; picking them up here
        // keeps the outlet list owned by the producer alone.
        while let Ok(outlet) = self.registrations.try_recv() {
            self.outlets.push(outlet);
        }
        self.outlets.retain(|o| o.alive.strong_count() > 0);
        for outlet in &self.outlets {
            let mut pending = value.clone();
            // Only this thread sends, so after at most one drain the slot has room.
            for _ in 0..2 {
                match outlet.tx.try_send(pending) {
                    Ok(()) => break,
                    Err(TrySendError::Full(v)) => {
                        let _ = outlet.drain.try_recv();
                        pending = v;
                    }
                    Err(TrySendError::Disconnected(_)) => break,
                }
            }
        }
    }

    /// Number of live readers (for diagnostics).
    pub fn reader_count(&mut self) -> usize {
        while let Ok(outlet) = self.registrations.try_recv() {
            self.outlets.push(outlet);
        }
        self.outlets.retain(|o| o.alive.strong_count() > 0);
        self.outlets.len()
    }
}

impl<T: Clone + Send> Subscriber<T> {
    /// The newest value published so far (or `None` before the first), without blocking.
    pub fn latest(&mut self) -> Option<&T> {
        self.refresh();
        self.newest.as_ref()
    }

    /// Like [`latest`](Self::latest) but `true` only if a value arrived since the last call.
    pub fn refresh(&mut self) -> bool {
        let mut fresh = false;
        loop {
            match self.rx.try_recv() {
                Ok(v) => {
                    self.newest = Some(v);
                    fresh = true;
                }
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return fresh,
            }
        }
    }

    /// Waits up to `timeout` for a value newer than the last one seen (for tests and for
    /// consumers that have nothing else to do).
    pub fn wait_newer(&mut self, timeout: std::time::Duration) -> Option<&T> {
        if !self.refresh() {
            match self.rx.recv_timeout(timeout) {
                Ok(v) => self.newest = Some(v),
                Err(_) => return None,
            }
            self.refresh();
        }
        self.newest.as_ref()
    }
}

impl<T: Clone + Send> Clone for Subscriber<T> {
    fn clone(&self) -> Self {
        let (outlet, subscriber) = new_mailbox(self.register.clone(), self.newest.clone());
        // If the publisher is gone, the clone simply keeps the last value.
        let _ = self.register.send(outlet);
        subscriber
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn reader_sees_only_the_newest_value() {
        let (mut tx, mut rx) = latest::<u32>();
        assert_eq!(rx.latest(), None);
        for i in 0..10 {
            tx.publish(i);
        }
        assert_eq!(rx.latest(), Some(&9));
        // Reading again without a new value keeps the last one.
        assert_eq!(rx.latest(), Some(&9));
        assert!(!rx.refresh());
        tx.publish(10);
        assert!(rx.refresh());
        assert_eq!(rx.latest(), Some(&10));
    }

    #[test]
    fn every_reader_gets_every_newest_value() {
        let (mut tx, mut a) = latest::<u32>();
        let mut b = tx.subscribe();
        tx.publish(1);
        let mut c = a.clone(); // starts from a's value
        assert_eq!(c.latest(), None);
        assert_eq!(a.latest(), Some(&1));
        let mut d = a.clone();
        assert_eq!(d.latest(), Some(&1));
        tx.publish(2);
        assert_eq!(a.latest(), Some(&2));
        assert_eq!(b.latest(), Some(&2));
        assert_eq!(c.latest(), Some(&2));
        assert_eq!(d.latest(), Some(&2));
    }

    #[test]
    fn dropped_readers_are_forgotten_and_never_block() {
        let (mut tx, rx) = latest::<u32>();
        let other = rx.clone();
        assert_eq!(tx.reader_count(), 2);
        drop(rx);
        drop(other);
        tx.publish(3);
        assert_eq!(tx.reader_count(), 0);
    }

    #[test]
    fn a_slow_reader_never_blocks_a_fast_producer() {
        let (mut tx, mut rx) = latest::<u64>();
        let producer = std::thread::spawn(move || {
            for i in 0..100_000u64 {
                tx.publish(i);
            }
        });
        let mut last = 0;
        while !producer.is_finished() {
            if let Some(&v) = rx.latest() {
                assert!(v >= last, "values must not go backwards: {v} after {last}");
                last = v;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        producer.join().unwrap();
        assert_eq!(rx.latest(), Some(&99_999));
    }

    #[test]
    fn wait_newer_returns_none_without_a_new_value() {
        let (mut tx, mut rx) = latest::<u8>();
        assert_eq!(rx.wait_newer(Duration::from_millis(1)), None);
        tx.publish(5);
        assert_eq!(rx.wait_newer(Duration::from_millis(1)), Some(&5));
        assert_eq!(rx.wait_newer(Duration::from_millis(1)), None);
    }
}
