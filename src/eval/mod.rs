//! Scanpath metrics, datasets and the evaluation runner.
//!
//! [`metrics`] holds the Fahimi & Bruce (2021) metrics, [`dataset`] reads OSIE-style datasets,
//! [`baselines`] the centre and Itti-Koch scanpaths, [`runner`] scores a [`runner::ScanpathSource`]
//! against a dataset split and the human inter-observer baseline, and [`table`] prints the paper's
//! Table I layout.

pub mod baselines;
pub mod dataset;
pub mod metrics;
pub mod runner;
pub mod table;
