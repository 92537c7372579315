//! gazepilot: a flight-side runtime that gives a drone human-like visual attention.
//!
//! Data flows one way: camera -> [`attention`] (GazeLNN scanpath + heatmap) -> policy ->
//! flight (MAVLink to PX4) and gimbal (serial to the servos). Each module owns one concern and
//! can be tested without the others.

pub mod attention;
pub mod bus;
pub mod camera;
pub mod config;
pub mod cpu;
pub mod eval;
pub mod flight;
pub mod gimbal;
pub mod perception;
pub mod pipeline;
pub mod planning;
pub mod policy;
pub mod recording;
pub mod sched;
pub mod sim;
pub mod stats;
pub mod tick;
pub mod time;
pub mod viz;
