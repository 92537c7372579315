//! Subcommand implementations; each turns arguments into library calls.
pub mod eval;
pub mod latency;
pub mod metrics;
pub mod predict;
