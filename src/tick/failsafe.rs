//! The failsafe rules, pure: from the ages and health flags of every input to "hold or fly".
//!
//! Each check is a reason bit. Any bit set holds (zero velocity, zero yaw rate, gimbal to
//! centre); the hold is released once every check has passed for `recover_after_ms`. A failed
//! thread is latched: it never recovers within this run. The reaction time is bounded by the
//! configured age plus one supervisor period.

use std::time::{Duration, Instant};

use serde::Serialize;

use crate::config::FailsafeConfig;
use crate::flight::FlightHealth;

/// The failsafe reasons, one bit each.
pub mod reason {
    pub const CAMERA_STALE: u32 = 1 << 0;
    pub const ATTENTION_STALE: u32 = 1 << 1;
    pub const TELEMETRY_STALE: u32 = 1 << 2;
    pub const HEARTBEAT_LOST: u32 = 1 << 3;
    pub const LEFT_OFFBOARD: u32 = 1 << 4;
    pub const SERVO_TIMEOUT: u32 = 1 << 5;
    pub const ACTION_INVALID: u32 = 1 << 6;
    pub const THREAD_FAILED: u32 = 1 << 7;

    pub const ALL: [(u32, &str); 8] = [
        (CAMERA_STALE, "camera_stale"),
        (ATTENTION_STALE, "attention_stale"),
        (TELEMETRY_STALE, "telemetry_stale"),
        (HEARTBEAT_LOST, "heartbeat_lost"),
        (LEFT_OFFBOARD, "left_offboard"),
        (SERVO_TIMEOUT, "servo_timeout"),
        (ACTION_INVALID, "action_invalid"),
        (THREAD_FAILED, "thread_failed"),
    ];

    /// The names of the bits set in `bits`.
    pub fn names(bits: u32) -> Vec<&'static str> {
        ALL.iter()
            .filter(|(bit, _)| bits & bit != 0)
            .map(|&(_, name)| name)
            .collect()
    }
}

/// What happened to the failsafe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeEventKind {
    /// A check failed.
    Triggered,
    /// A check passes again (the hold stays until every check passed for a while).
    Cleared,
    /// Every check passed for `recover_after_ms`: the policy flies again.
    Released,
}

/// One failsafe transition.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FailsafeEvent {
    /// Milliseconds since the runtime started.
    pub at_ms: u64,
    pub kind: FailsafeEventKind,
    /// The check's name (see [`reason::ALL`]); `hold` for a release.
    pub reason: &'static str,
}

/// The newest inputs, as the supervisor samples them.
#[derive(Debug, Clone, Copy)]
pub struct Inputs {
    pub now: Instant,
    pub camera_at: Option<Instant>,
    /// `None` when attention is disabled or produced nothing yet (see `attention_enabled`).
    pub attention_at: Option<Instant>,
    pub attention_enabled: bool,
    pub telemetry_at: Option<Instant>,
    pub flight: Option<FlightHealth>,
    /// Gimbal feedback time and its timeout flag; `None` before the first (or without a gimbal).
    pub servo: Option<(Instant, bool)>,
    pub gimbal_enabled: bool,
    pub last_action_rejected: Option<Instant>,
    pub thread_failed: bool,
}

/// The failsafe state machine.
#[derive(Debug, Clone)]
pub struct Failsafe {
    config: FailsafeConfig,
    started: Instant,
    reasons: u32,
    holding: bool,
    healthy_since: Option<Instant>,
}

fn stale(at: Option<Instant>, now: Instant, max_ms: u64) -> bool {
    at.is_none_or(|at| now.saturating_duration_since(at) > Duration::from_millis(max_ms))
}

impl Failsafe {
    /// Starts holding: nothing has been heard yet.
    pub fn new(config: FailsafeConfig, started: Instant) -> Self {
        Self {
            config,
            started,
            reasons: 0,
            holding: true,
            healthy_since: None,
        }
    }

    pub fn reasons(&self) -> u32 {
        self.reasons
    }

    /// The reason bits for `inputs`.
    pub fn check(&self, inputs: &Inputs) -> u32 {
        let c = &self.config;
        let now = inputs.now;
        let mut bits = 0;
        if stale(inputs.camera_at, now, c.camera_max_age_ms) {
            bits |= reason::CAMERA_STALE;
        }
        if inputs.attention_enabled && stale(inputs.attention_at, now, c.attention_max_age_ms) {
            bits |= reason::ATTENTION_STALE;
        }
        if stale(inputs.telemetry_at, now, c.telemetry_max_age_ms) {
            bits |= reason::TELEMETRY_STALE;
        }
        match inputs.flight {
            Some(health) => {
                if !health.heartbeat_ok {
                    bits |= reason::HEARTBEAT_LOST;
                }
                if health.left_offboard {
                    bits |= reason::LEFT_OFFBOARD;
                }
            }
            None => bits |= reason::HEARTBEAT_LOST,
        }
        if inputs.gimbal_enabled {
            let timed_out = match inputs.servo {
                Some((at, flag)) => flag || stale(Some(at), now, c.servo_feedback_max_age_ms),
                None => true,
            };
            if timed_out {
                bits |= reason::SERVO_TIMEOUT;
            }
        }
        if inputs
            .last_action_rejected
            .is_some_and(|at| !stale(Some(at), now, c.action_hold_ms))
        {
            bits |= reason::ACTION_INVALID;
        }
        if inputs.thread_failed {
            bits |= reason::THREAD_FAILED;
        }
        bits
    }

    /// Updates the state; pushes the transitions onto `events`. Returns whether to hold.
    pub fn update(&mut self, inputs: &Inputs, events: &mut Vec<FailsafeEvent>) -> bool {
        let bits = self.check(inputs);
        let at_ms = inputs
            .now
            .saturating_duration_since(self.started)
            .as_millis() as u64;
        for &(bit, name) in &reason::ALL {
            let (was, is) = (self.reasons & bit != 0, bits & bit != 0);
            if was != is {
                events.push(FailsafeEvent {
                    at_ms,
                    kind: if is {
                        FailsafeEventKind::Triggered
                    } else {
                        FailsafeEventKind::Cleared
                    },
                    reason: name,
                });
            }
        }
        self.reasons = bits;
        if bits != 0 {
            self.holding = true;
            self.healthy_since = None;
        } else if self.holding {
            let since = *self.healthy_since.get_or_insert(inputs.now);
            if inputs.now.saturating_duration_since(since)
                >= Duration::from_millis(self.config.recover_after_ms)
            {
                self.holding = false;
                events.push(FailsafeEvent {
                    at_ms,
                    kind: FailsafeEventKind::Released,
                    reason: "hold",
                });
            }
        }
        self.holding
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn healthy(now: Instant) -> Inputs {
        Inputs {
            now,
            camera_at: Some(now),
            attention_at: Some(now),
            attention_enabled: true,
            telemetry_at: Some(now),
            flight: Some(FlightHealth {
                stamp: now,
                heartbeat_ok: true,
                px4_offboard: true,
                armed: true,
                engaged: true,
                left_offboard: false,
                command_fresh: true,
                rejected_commands: 0,
                failed_commands: 0,
            }),
            servo: Some((now, false)),
            gimbal_enabled: true,
            last_action_rejected: None,
            thread_failed: false,
        }
    }

    #[test]
    fn holds_at_start_releases_after_recovery_time_and_reacts_to_each_input() {
        let t0 = crate::time::test_instant();
        let config = FailsafeConfig {
            recover_after_ms: 100,
            ..FailsafeConfig::default()
        };
        let mut failsafe = Failsafe::new(config, t0);
        let mut events = Vec::new();
        assert!(
            failsafe.update(&healthy(t0), &mut events),
            "holds until healthy long enough"
        );
        let t1 = t0 + Duration::from_millis(150);
        assert!(!failsafe.update(&healthy(t1), &mut events));
        assert_eq!(events.last().unwrap().kind, FailsafeEventKind::Released);

        let t2 = t1 + Duration::from_millis(10);
        type Spoil = fn(&mut Inputs);
        let cases: [(Spoil, u32); 7] = [
            (
                |i| i.camera_at = Some(i.now - Duration::from_secs(1)),
                reason::CAMERA_STALE,
            ),
            (|i| i.attention_at = None, reason::ATTENTION_STALE),
            (|i| i.telemetry_at = None, reason::TELEMETRY_STALE),
            (
                |i| i.flight.as_mut().unwrap().heartbeat_ok = false,
                reason::HEARTBEAT_LOST,
            ),
            (
                |i| i.flight.as_mut().unwrap().left_offboard = true,
                reason::LEFT_OFFBOARD,
            ),
            (|i| i.servo = Some((i.now, true)), reason::SERVO_TIMEOUT),
            (
                |i| i.last_action_rejected = Some(i.now),
                reason::ACTION_INVALID,
            ),
        ];
        for (spoil, bit) in cases {
            let mut inputs = healthy(t2);
            spoil(&mut inputs);
            assert_eq!(failsafe.check(&inputs), bit, "{:?}", reason::names(bit));
        }
        let mut inputs = healthy(t2);
        inputs.gimbal_enabled = false;
        inputs.servo = None;
        inputs.attention_enabled = false;
        inputs.attention_at = None;
        assert_eq!(
            failsafe.check(&inputs),
            0,
            "disabled stages are not checked"
        );
    }
}
