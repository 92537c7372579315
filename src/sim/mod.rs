//! The built-in simulator (`gazepilot sim`).
//!
//! - pure pieces: a [`world`], a ray-cast camera ([`render`] with its per-tile [`culling`],
//!   [`camera`]), a multicopter
//!   ([`vehicle`]), [`voxels`] statistics and a [`topdown`] map;
//! - the runtime's peers: a simulated PX4 ([`px4`]: its rules, and a UDP endpoint that times
//!   datagrams by their kernel stamps, [`arrival`]) and the SCS
//!   servos ([`servos`]: their motion, and a pty bus);
//! - a mission along its [`route`] and its outputs ([`runner`], [`sweep`]), flown by one of
//!   two executors of the flight core: [`lockstep`] (in memory on a manual clock,
//!   deterministic) or [`sil`] (the threaded runtime over UDP and a pty, in real time);
//! - the learned policy's [`training`] environment: the same vehicle, servos, camera,
//!   observation builder and action shaper, stepped at the policy rate without the runtime.
//!
//! # Frames and units
//! - **World**: NED like PX4's LOCAL_NED, metres: x north, y east, z down. The floor is the
//!   plane z = 0 and the ceiling z = -ceiling height, so flying altitudes have negative z
//!   (start and goal sit at z = [`world::FLIGHT_Z`] = -1.5 m).
//! - **Headings** (vehicle yaw, camera yaw): radians from north, positive toward east
//!   (clockwise seen from above), as PX4's yaw.
//! - **Vehicle body**: yaw-only FRD (x forward, y right, z down). Roll and pitch from
//!   accelerating are reported ([`vehicle::Vehicle::attitude`]) but do not move the camera.
//! - **Gimbal**: pan = yaw relative to the vehicle (positive right), tilt = pitch (positive up).
//! - **Camera optical frame**: x right, y down, z forward (RealSense); depth is z in
//!   millimetres (Z16), 0 = no data.
//! - **Images**: row-major, top row first; pixel (u, v) has its centre at (u + 0.5, v + 0.5).

pub mod arrival;
pub mod camera;
pub mod culling;
pub mod geometry;
pub mod lockstep;
pub mod px4;
pub mod render;
pub mod rng;
pub mod route;
pub mod runner;
pub mod servos;
pub mod sil;
pub mod soak;
pub mod strip;
pub mod sweep;
pub mod texture;
pub mod topdown;
pub mod training;
pub mod vehicle;
pub mod voxels;
pub mod world;

use std::path::PathBuf;

pub use render::{CameraPose, GimbalMount, Intrinsics, RenderSettings, RenderedFrame, Renderer};
pub use topdown::{render_topdown, save_topdown, TopDownLayers};
pub use vehicle::{Vehicle, VehicleParams, VehicleState, VelocitySetpoint};
pub use voxels::{HeatmapMask, HitSummary, VoxelGrid, VoxelStatistics, VoxelSummary};
pub use world::{World, WorldBuilder, LAYOUTS};

/// Errors of the simulator's building blocks, each naming the bad value and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("unknown world layout {name:?}; expected one of: {expected}")]
    UnknownWorld { name: String, expected: String },
    #[error("world {world:?} with seed {seed}: no collision-free path from start to goal after {attempts} attempts")]
    NoFreePath {
        world: String,
        seed: u64,
        attempts: u64,
    },
    #[error("camera resolution {width}x{height} is not supported; expected {expected}")]
    BadResolution {
        width: u32,
        height: u32,
        expected: String,
    },
    #[error("frame buffer is {}x{} but the renderer draws {}x{}", frame.0, frame.1, renderer.0, renderer.1)]
    FrameMismatch {
        frame: (u32, u32),
        renderer: (u32, u32),
    },
    #[error("{0}")]
    Invalid(#[from] crate::bus::ConfigIssues),
    #[error("setpoint velocity {velocity:?} m/s, yaw rate {yaw_rate} rad/s is not finite")]
    BadSetpoint { velocity: [f64; 3], yaw_rate: f64 },
    #[error("{what} has {len} values but is declared {width}x{height} (expected width * height > 0 values)")]
    BufferSize {
        what: &'static str,
        len: usize,
        width: u32,
        height: u32,
    },
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        source: std::io::Error,
    },
    #[error("cannot write image {path}: {source}")]
    Image {
        path: PathBuf,
        source: image::ImageError,
    },
}
