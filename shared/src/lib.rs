//! The vocabulary every arcrl process speaks: environments and tasks, the random number
//! generator, and (in later modules) the neural-network core, messages and configuration.

pub mod env;
pub mod ipc;
pub mod metrics;
pub mod nn;
pub mod phi;
pub mod repr;
pub mod rng;
pub mod rollout;
pub mod tensorboard;
