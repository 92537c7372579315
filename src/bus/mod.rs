//! The bottom of the crate: the vocabulary every module shares and nothing else.
//!
//! - [`latest`](mod@latest): the latest-value hand-off slot and [`Stamped`] values, which the
//!   executors, the MAVLink link, the gimbal's serial thread and the simulator pass data through.
//! - [`issue`]: the one config-issue type, the [`Validate`] trait of every config table and the
//!   [`Checker`] that collects every issue of a table.

pub mod issue;
pub mod latest;

pub use issue::{collect, Bounded, Checker, ConfigIssue, ConfigIssues, Validate};
pub use latest::{latest, lock, LatestReader, LatestWriter, Stamped};
