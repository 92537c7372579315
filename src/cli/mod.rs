//! Subcommand implementations; each turns arguments into library calls.
pub mod check_config;
pub mod eval;
pub mod latency;
pub mod metrics;
pub mod predict;
pub mod record;
pub mod replay;
pub mod run;
pub mod sim;
