//! Bytes from PX4, as the MAVLink rx thread takes them: decoded (MAVLink 1 or 2), folded into
//! the telemetry, acks handed to the offboard state machine, which then streams a setpoint.
#![no_main]

use std::time::{Duration, Instant};

use gazepilot::flight::telemetry::{Applied, Source};
use gazepilot::flight::{FlightConfig, OffboardController, Telemetry};
use libfuzzer_sys::fuzz_target;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;

fuzz_target!(|data: &[u8]| {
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
    let mut reader = mavlink::MavlinkReader::new(data);
    // Every decode consumes at least one byte, so this bounds the loop.
    for step in 0..=data.len() as u64 {
        let now = start + Duration::from_millis(20 * step);
        match reader.read_any_message::<MavMessage>() {
            Ok((header, message)) => {
                if let Applied::Ack(ack) = telemetry.apply(&header, &message, source, now) {
                    controller.on_ack(&ack, now);
                }
            }
            Err(MessageReadError::Io(_)) => break,
            Err(_) => {}
        }
        let _ = controller.update(&telemetry, now);
        let _ = controller.setpoint(None, now);
        let _ = controller.health(now);
        controller.events().for_each(drop);
    }
});
