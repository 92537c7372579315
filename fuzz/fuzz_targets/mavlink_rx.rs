//! Bytes from PX4, as the MAVLink rx thread takes them: framed and parsed by the link's
//! decoder (MAVLink 1 or 2; the first byte's low bit turns the signature check on), folded into
//! the telemetry, acks handed to the offboard state machine, which then streams a setpoint.
#![no_main]

use std::time::{Duration, Instant};

use gazepilot::flight::signing::{SigningKey, Verifier};
use gazepilot::flight::telemetry::{Applied, Source};
use gazepilot::flight::wire::{Decoder, Received};
use gazepilot::flight::{FlightConfig, OffboardController, Telemetry};
use libfuzzer_sys::fuzz_target;
use mavlink::error::MessageReadError;

/// 2026-01-01, as the signature check's calendar.
const UNIX_NOW: Duration = Duration::from_secs(1_767_225_600);

fuzz_target!(|data: &[u8]| {
    let Some((&mode, bytes)) = data.split_first() else {
        return;
    };
    let start = Instant::now();
    let config = FlightConfig {
        allow_offboard: true,
        allow_arm: true,
        ..FlightConfig::default()
    };
    let mut controller = OffboardController::new(&config, start);
    let mut telemetry = Telemetry::default();
    let source = Source {
        system_id: 1,
        component_id: 1,
    };
    let verifier = (mode & 1 == 1).then(|| Verifier::new(SigningKey::new([mode; 32])));
    let mut decoder = Decoder::new(bytes, verifier);
    // Every decode consumes at least one byte, so this bounds the loop.
    for step in 0..=bytes.len() as u64 {
        let now = start + Duration::from_millis(20 * step);
        match decoder.next(UNIX_NOW + Duration::from_millis(20 * step)) {
            Ok(Received::Message(header, message)) => {
                if let Applied::Ack(ack) = telemetry.apply(&header, &message, source, now) {
                    controller.on_ack(&ack, now);
                }
            }
            Ok(Received::Rejected(_)) => {}
            Err(MessageReadError::Io(_)) => break,
            Err(_) => {}
        }
        let _ = controller.update(&telemetry, now);
        let _ = controller.setpoint(None, now);
        let _ = controller.health(now);
        controller.events().for_each(drop);
    }
});
