//! The TRPO learner for goal-conditioned policies.
