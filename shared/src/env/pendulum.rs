//! Gymnasium `Pendulum-v1`, exactly: the TRPO sanity check with published results.
//!
//! g = 10, m = l = 1, dt = 0.05, max speed 8, max torque 2, 200 steps, reward
//! `−(θ² + 0.1 θ̇² + 0.001 u²)` with θ normalised to [−π, π), computed on the state before the step.
//! The observation (and state) is `(cos θ, sin θ, θ̇)`; there is no goal.

use super::{apply_common, check_state, Env, EnvConfig, EnvError, EnvSpec};
use crate::rng::Rng;
use std::f32::consts::PI;

/// Gravity (m/s²), as in Pendulum-v1's default `g=10.0`.
pub const GRAVITY: f32 = 10.0;
/// Integration step (s).
pub const DT: f32 = 0.05;
/// Angular speed limit (rad/s).
pub const MAX_SPEED: f32 = 8.0;
/// Torque limit (N·m).
pub const MAX_TORQUE: f32 = 2.0;

/// The pendulum swing-up task.
pub struct Pendulum {
    spec: EnvSpec,
    theta: f32,
    theta_dot: f32,
}

/// θ wrapped to [−π, π), as gymnasium's `angle_normalize`.
pub fn angle_normalize(x: f32) -> f32 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// One Pendulum-v1 update from `(θ, θ̇)` under torque `u` (already clipped): new `(θ, θ̇)` and reward.
pub fn pendulum_update(theta: f32, theta_dot: f32, u: f32) -> (f32, f32, f32) {
    let (g, m, l) = (GRAVITY, 1.0f32, 1.0f32);
    let cost = angle_normalize(theta).powi(2) + 0.1 * theta_dot * theta_dot + 0.001 * u * u;
    let new_dot = theta_dot + (3.0 * g / (2.0 * l) * theta.sin() + 3.0 / (m * l * l) * u) * DT;
    let new_dot = new_dot.clamp(-MAX_SPEED, MAX_SPEED);
    let new_theta = theta + new_dot * DT;
    (new_theta, new_dot, -cost)
}

impl Pendulum {
    /// Pendulum-v1 with 200 steps per episode.
    pub fn new(config: &EnvConfig) -> Result<Self, EnvError> {
        let mut spec = EnvSpec {
            name: "pendulum",
            state_dim: 3,
            action_dim: 1,
            goal_dim: 0,
            action_low: vec![-MAX_TORQUE],
            action_high: vec![MAX_TORQUE],
            horizon: 200,
            epsilon: 1.0,
            choices: None,
        };
        apply_common(&mut spec, config)?;
        Ok(Self { spec, theta: 0.0, theta_dot: 0.0 })
    }

    fn write(&self, out: &mut [f32]) {
        out[0] = self.theta.cos();
        out[1] = self.theta.sin();
        out[2] = self.theta_dot;
    }
}

impl Env for Pendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// θ ~ U(−π, π), θ̇ ~ U(−1, 1), as Pendulum-v1's reset.
    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        self.theta = rng.range(-PI, PI);
        self.theta_dot = rng.range(-1.0, 1.0);
        self.write(state);
    }

    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        check_state(&self.spec, state)?;
        let norm = (state[0] * state[0] + state[1] * state[1]).sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(EnvError::InvalidState {
                env: self.spec.name,
                reason: format!("(cos θ, sin θ) must have unit norm, got {norm}"),
            });
        }
        self.theta = state[1].atan2(state[0]);
        self.theta_dot = state[2].clamp(-MAX_SPEED, MAX_SPEED);
        Ok(())
    }

    fn state(&self, out: &mut [f32]) {
        self.write(out);
    }

    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        let (t, d, r) = pendulum_update(self.theta, self.theta_dot, action[0]);
        self.theta = t;
        self.theta_dot = d;
        self.write(next_state);
        r
    }

    fn sample_goal(&mut self, _rng: &mut Rng, _goal: &mut [f32]) {}
}
