//! The representation server: keeps a sliding dataset of fresh rollouts, recomputes the
//! actionable distance with the newest policy, refits the ARC embedding φ (or a baseline), publishes
//! each φ as a new version, and answers φ(s) requests.

pub mod arc;
pub mod dact;
pub mod dataset;
pub mod methods;
pub mod psi;
pub mod refit;
pub mod server;
pub mod service;
pub mod state;
