//! The pan-tilt gimbal: Feetech SCS servo protocol, serial driver, calibration.
//!
//! - [`scs`]: the wire codec (pure, no I/O).
//! - [`calibration`]: the `[gimbal]` config section and angle <-> raw conversion.
//! - [`driver`]: the serial thread (write goals, read potentiometers, health counters).
//! - [`emulator`]: the servo side of the bus, for tests and the simulator.

pub mod calibration;
pub mod driver;
pub mod emulator;
pub mod scs;

pub use calibration::{AxisCalibration, AxisConfig, GimbalConfig};
pub use driver::{
    open_port, AxisFeedback, AxisReading, BusCounters, GimbalCommand, GimbalDriver, GimbalError,
    GimbalFeedback, GimbalThread, ServoPort,
};
// The serial thread hands off through the crate's one latest-value slot.
