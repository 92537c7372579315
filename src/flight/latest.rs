//! The latest-value hand-off the link's threads use; it lives in [`crate::pipeline::latest`]
//! (one generic slot for the whole crate) and is re-exported here so existing paths keep working.

pub use crate::pipeline::latest::{LatestReader, LatestWriter};
