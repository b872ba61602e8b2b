//! The TRPO learner for goal-conditioned policies: GAE, conjugate gradient, the TRPO step, the
//! value baseline, VIME's exploration bonus, and the in-process trainer.

pub mod cg;
pub mod checkpoint;
pub mod gae;
pub mod inbox;
pub mod pipeline;
pub mod trainer;
pub mod trpo;
pub mod update;
pub mod value;
pub mod vime;
