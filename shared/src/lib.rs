//! The vocabulary every arcrl process speaks: environments and tasks, the random number
//! generator, the neural-network core, messages and services, run configuration and presets,
//! metrics and representation settings.

pub mod check;
pub mod config;
pub mod env;
pub mod exit;
pub mod ipc;
pub mod kmeans;
pub mod metrics;
pub mod nn;
pub mod phi;
pub mod phi_files;
pub mod repr;
pub mod rng;
pub mod rollout;
pub mod run_dir;
pub mod tensorboard;
