//! MAVLink to PX4: offboard state machine, setpoint stream, telemetry.
//!
//! - [`telemetry`]: pure parsing of PX4's messages into [`Telemetry`];
//! - [`setpoint`]: pure builders of what we send (setpoints, heartbeat, commands);
//! - [`offboard`]: the offboard state machine, the hand-back at a stop and the [`FlightHealth`]
//!   flags, time injected;
//! - [`wire`]: frames in and out (sequence numbers, signature checks, parsing);
//! - [`signing`]: MAVLink 2 message signing (the key, signer and verifier);
//! - [`port`]: the byte transports (UDP in and out, serial);
//! - [`link`]: the rx and tx threads around them (hand-offs from [`crate::bus`]);
//! - [`config`]: the `[flight]` config section.

pub mod config;
pub mod link;
pub mod offboard;
pub mod port;
pub mod setpoint;
pub mod signing;
pub mod telemetry;
pub mod wire;

pub use config::{ConnectionSpec, FlightConfig, OnExit, SigningConfig, TelemetryRates};
pub use link::{FlightLink, LinkError, LinkIo, LinkStats, SentSetpoint, SignatureDrops};
pub use offboard::{FlightEvent, FlightHealth, OffboardController};
pub use setpoint::{Target, VelocityCommand};
pub use telemetry::{LandedState, Telemetry};
