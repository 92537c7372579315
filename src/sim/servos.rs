//! The simulated pan-tilt servo bus: two SCS servos served on a pseudo-terminal (through
//! [`crate::gimbal::emulator`]) that move toward their goal positions at a limited rate and
//! report their potentiometers with seeded noise, inside the 0..=1023 range.
//!
//! The runtime's serial thread writes goals and reads positions over the pty as it would on the
//! drone; the simulator steps the motion in sim time ([`SimServos::step`]) and points the
//! rendered camera at the servos' true (noise-free) positions.

use std::path::Path;

use crate::gimbal::emulator::{EmulatedServo, PtyServoBus, ServoBusEmulator};
use crate::gimbal::scs::POSITION_MAX;

use super::rng::SplitMix64;
use super::SimError;
use crate::bus::{Checker, Validate};

/// How the simulated servos move and read back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoParams {
    /// Largest speed in counts per second (an SCS15 at 6 V: about 0.16 s per 60 degrees,
    /// about 1280 counts/s; a loaded head is slower).
    pub max_speed_counts_s: f64,
    /// First-order lag of the loaded head, seconds: the servo closes `1 - exp(-dt / tau)` of
    /// the distance to its goal each step (then the speed limit applies); 0: none.
    pub time_constant_s: f64,
    /// Standard deviation of the potentiometer noise, counts.
    pub noise_std_counts: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        Self {
            max_speed_counts_s: 1000.0,
            time_constant_s: 0.0,
            noise_std_counts: 1.0,
        }
    }
}

/// Named by their `[sim]` keys, where [`super::runner::SimSettings`] reports them.
impl Validate for ServoParams {
    fn check(&self, check: &mut Checker<'_>) {
        check.positive("servo_max_speed_counts_s", self.max_speed_counts_s, 1e6);
        check.range_in(
            "servo_time_constant_s",
            self.time_constant_s,
            [0.0, 5.0],
            "seconds (0: no lag)",
        );
        check.range_in(
            "servo_noise_std_counts",
            self.noise_std_counts,
            [0.0, 50.0],
            "counts",
        );
    }
}

/// One servo's physics: a rate-limited approach to the goal plus a noisy reading.
#[derive(Debug, Clone)]
pub struct ServoMotion {
    position: f64,
    params: ServoParams,
    rng: SplitMix64,
}

impl ServoMotion {
    pub fn new(position: u16, params: ServoParams, seed: u64) -> Self {
        Self {
            position: f64::from(position.min(POSITION_MAX)),
            params,
            rng: SplitMix64::new(seed),
        }
    }

    /// The true position in counts (fractional).
    pub fn position(&self) -> f64 {
        self.position
    }

    /// Moves toward `goal` for `dt` seconds at most at the rate limit.
    pub fn step(&mut self, goal: u16, dt: f64) {
        let goal = f64::from(goal.min(POSITION_MAX));
        let dt = dt.max(0.0);
        let max_step = self.params.max_speed_counts_s * dt;
        let tau = self.params.time_constant_s;
        let share = match tau > 0.0 {
            true => 1.0 - (-dt / tau).exp(),
            false => 1.0,
        };
        self.position += ((goal - self.position) * share).clamp(-max_step, max_step);
    }

    /// A potentiometer reading: the position plus Gaussian noise, rounded into 0..=1023.
    pub fn reading(&mut self) -> u16 {
        let noisy = self.position + self.params.noise_std_counts * self.rng.gaussian();
        noisy.round().clamp(0.0, f64::from(POSITION_MAX)) as u16
    }
}

/// The two servos on a pseudo-terminal.
pub struct SimServos {
    bus: PtyServoBus,
    ids: [u8; 2],
    motion: [ServoMotion; 2],
}

impl SimServos {
    /// Serves servos `pan_id` and `tilt_id` (both at `centre` counts) on a new pty.
    pub fn spawn(
        pan_id: u8,
        tilt_id: u8,
        centre: u16,
        params: ServoParams,
        seed: u64,
    ) -> Result<Self, SimError> {
        params.validate()?;
        let mut servos = [
            EmulatedServo::new(pan_id, centre),
            EmulatedServo::new(tilt_id, centre),
        ];
        for servo in &mut servos {
            servo.follow_goal = false;
        }
        let bus = PtyServoBus::spawn(ServoBusEmulator::new(servos.to_vec())).map_err(|e| {
            SimError::Io {
                what: "serving the simulated servo bus on a pseudo-terminal",
                source: e,
            }
        })?;
        Ok(Self {
            bus,
            ids: [pan_id, tilt_id],
            motion: [
                ServoMotion::new(centre, params, seed),
                ServoMotion::new(centre, params, seed ^ 0x9e37_79b9_7f4a_7c15),
            ],
        })
    }

    /// The device path the runtime's serial thread opens.
    pub fn path(&self) -> &Path {
        self.bus.path()
    }

    /// Advances both servos by `dt` seconds and publishes fresh noisy readings.
    pub fn step(&mut self, dt: f64) {
        let mut bus = self.bus.bus();
        for (id, motion) in self.ids.iter().zip(&mut self.motion) {
            if let Some(servo) = bus.servo_mut(*id) {
                motion.step(servo.goal_position(), dt);
                servo.set_present_position(motion.reading());
            }
        }
    }

    /// True positions in counts (pan, tilt), for the renderer.
    pub fn positions(&self) -> [f64; 2] {
        [self.motion[0].position(), self.motion[1].position()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motion_is_rate_limited_and_reaches_the_goal() {
        let params = ServoParams {
            max_speed_counts_s: 100.0,
            time_constant_s: 0.0,
            noise_std_counts: 0.0,
        };
        let mut servo = ServoMotion::new(512, params, 1);
        servo.step(712, 0.5);
        assert_eq!(servo.position(), 562.0);
        servo.step(712, 10.0);
        assert_eq!(servo.position(), 712.0);
        servo.step(5000, 100.0);
        assert_eq!(servo.position(), f64::from(POSITION_MAX));
    }

    #[test]
    fn readings_are_noisy_seeded_and_in_range() {
        let params = ServoParams {
            max_speed_counts_s: 100.0,
            time_constant_s: 0.0,
            noise_std_counts: 3.0,
        };
        let read = |seed| {
            let mut s = ServoMotion::new(1023, params, seed);
            (0..200).map(|_| s.reading()).collect::<Vec<_>>()
        };
        let a = read(7);
        assert_eq!(a, read(7), "same seed, same noise");
        assert_ne!(a, read(8));
        assert!(a.iter().all(|&r| r <= POSITION_MAX));
        assert!(a.iter().any(|&r| r < 1023), "noise moves readings");
        let mean = a.iter().map(|&r| f64::from(r)).sum::<f64>() / a.len() as f64;
        assert!((1015.0..=1023.0).contains(&mean), "mean {mean}");
    }

    #[test]
    fn bad_params_are_rejected_by_name() {
        let params = ServoParams {
            max_speed_counts_s: -1.0,
            time_constant_s: 0.0,
            noise_std_counts: 1.0,
        };
        let error = params.validate().unwrap_err().to_string();
        assert!(error.contains("max_speed_counts_s"), "{error}");
        let too_fast = ServoParams {
            max_speed_counts_s: 2e6,
            ..params
        };
        assert!(too_fast.validate().is_err(), "a bound of 1e6 counts/s");
    }

    #[test]
    fn a_lagging_servo_closes_a_share_of_the_distance_each_step_within_the_speed_limit() {
        let params = ServoParams {
            max_speed_counts_s: 400.0,
            time_constant_s: 0.25,
            noise_std_counts: 0.0,
        };
        let mut servo = ServoMotion::new(500, params, 1);
        // Far from the goal the speed limit binds: 400 counts/s * 0.02 s.
        servo.step(900, 0.02);
        assert!(
            (servo.position() - 508.0).abs() < 1e-9,
            "{}",
            servo.position()
        );
        // Near it the lag does: 1 - exp(-0.02 / 0.25) of the 10 counts left.
        let mut near = ServoMotion::new(890, params, 1);
        near.step(900, 0.02);
        let expected = 890.0 + 10.0 * (1.0 - (-0.08f64).exp());
        assert!(
            (near.position() - expected).abs() < 1e-9,
            "{}",
            near.position()
        );
        // After 3 s (1 s at the speed limit, then the lag's tail) it is within a count.
        for _ in 0..150 {
            servo.step(900, 0.02);
        }
        assert!(
            (servo.position() - 900.0).abs() < 1.0,
            "{}",
            servo.position()
        );
        let mut bad = params;
        bad.time_constant_s = -1.0;
        assert_eq!(bad.validate().unwrap_err()[0].key, "servo_time_constant_s");
    }
}
