//! The representation server: keeps a sliding dataset of fresh rollouts, recomputes the
//! actionable distance with the newest policy, refits the ARC embedding φ, publishes each φ as a
//! new version, and answers φ(s) requests.

pub mod arc;
pub mod dact;
