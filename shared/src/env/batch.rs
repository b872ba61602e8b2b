//! Many environments stepped in parallel, writing into caller-owned flat buffers.

use super::{Env, EnvError, EnvSpec};
use crate::rng::Rng;
use rayon::prelude::*;

/// One environment with its own random stream and current goal.
struct Slot {
    env: Box<dyn Env>,
    rng: Rng,
}

/// A batch of environments of one preset, stepped in lockstep with rayon.
///
/// All buffers are flat `f32` slices owned by the caller (row `i` belongs to environment `i`), so
/// an actor can point them straight into a loaned shared-memory sample; nothing is allocated per step.
pub struct EnvBatch {
    slots: Vec<Slot>,
    spec: EnvSpec,
    /// Start states and goals (one row per environment) every episode begins with, instead of
    /// sampled ones (see [`EnvBatch::fix_episodes`]).
    fixed: Option<(Vec<f32>, Vec<f32>)>,
}

impl EnvBatch {
    /// `n` environments built by `make`, environment `i` seeded with stream `i` of `seed`.
    pub fn new(
        n: usize,
        seed: u64,
        mut make: impl FnMut() -> Result<Box<dyn Env>, EnvError>,
    ) -> Result<Self, EnvError> {
        let mut slots = Vec::with_capacity(n);
        for i in 0..n {
            slots.push(Slot { env: make()?, rng: Rng::stream(seed, i as u64) });
        }
        let spec = match slots.first() {
            Some(s) => s.env.spec().clone(),
            None => make()?.spec().clone(),
        };
        Ok(Self { slots, spec, fixed: None })
    }

    /// The shared spec of every environment in the batch.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Each environment's random stream (for checkpoints: its episodes follow from it).
    pub fn rngs(&self) -> Vec<Rng> {
        self.slots.iter().map(|s| s.rng.clone()).collect()
    }

    /// Continues every environment's random stream from [`EnvBatch::rngs`]; refused when the
    /// count differs.
    pub fn set_rngs(&mut self, rngs: Vec<Rng>) -> Result<(), String> {
        if rngs.len() != self.slots.len() {
            return Err(format!("{} random streams for {} environments", rngs.len(), self.slots.len()));
        }
        for (slot, r) in self.slots.iter_mut().zip(rngs) {
            slot.rng = r;
        }
        Ok(())
    }

    /// Makes every episode of environment `i` start at `starts` row `i` with goal row `i` (an
    /// evaluation on chosen pairs); refused when the counts or a state do not fit.
    pub fn fix_episodes(&mut self, starts: &[f32], goals: &[f32]) -> Result<(), EnvError> {
        let (sd, gd, n) = (self.spec.state_dim, self.spec.goal_dim, self.slots.len());
        for (what, got, expected) in [("starts", starts.len(), n * sd), ("goals", goals.len(), n * gd)] {
            if got != expected {
                return Err(EnvError::Length { env: self.spec.name, what, got, expected });
            }
        }
        for (slot, start) in self.slots.iter_mut().zip(starts.chunks_exact(sd.max(1))) {
            slot.env.reset_to(start)?;
        }
        self.fixed = Some((starts.to_vec(), goals.to_vec()));
        Ok(())
    }

    /// Resets every environment to a sampled start state and samples a goal for each (or to its
    /// fixed pair, see [`EnvBatch::fix_episodes`]).
    pub fn reset_all(&mut self, states: &mut [f32], goals: &mut [f32]) {
        let (sd, gd) = (self.spec.state_dim, self.spec.goal_dim);
        if let Some((starts, fixed_goals)) = &self.fixed {
            for (slot, start) in self.slots.iter_mut().zip(starts.chunks_exact(sd.max(1))) {
                slot.env.reset_to(start).expect("fixed starts were checked by fix_episodes");
            }
            states[..starts.len()].copy_from_slice(starts);
            goals.copy_from_slice(fixed_goals);
            return;
        }
        let states = states.par_chunks_mut(sd);
        if gd == 0 {
            self.slots.par_iter_mut().zip(states).for_each(|(slot, s)| {
                slot.env.reset(&mut slot.rng, s);
            });
            return;
        }
        self.slots.par_iter_mut().zip(states).zip(goals.par_chunks_mut(gd)).for_each(|((slot, s), g)| {
            slot.env.reset(&mut slot.rng, s);
            slot.env.sample_goal(&mut slot.rng, g);
        });
    }

    /// Steps environment `i` with action row `i` towards goal row `i`, writing the next state,
    /// reward and success flag (1.0 / 0.0) of each. Fails on the first bad action.
    pub fn step_all(
        &mut self,
        actions: &[f32],
        goals: &[f32],
        next_states: &mut [f32],
        rewards: &mut [f32],
        successes: &mut [f32],
    ) -> Result<(), EnvError> {
        let (sd, ad, gd) = (self.spec.state_dim, self.spec.action_dim, self.spec.goal_dim);
        let n = self.slots.len();
        for (what, got, want) in [
            ("actions", actions.len(), n * ad),
            ("goals", goals.len(), n * gd),
            ("next_states", next_states.len(), n * sd),
            ("rewards", rewards.len(), n),
            ("successes", successes.len(), n),
        ] {
            if got != want {
                return Err(EnvError::Length { env: self.spec.name, what, got, expected: want });
            }
        }
        self.slots
            .par_iter_mut()
            .zip(actions.par_chunks(ad))
            .zip(next_states.par_chunks_mut(sd))
            .zip(rewards.par_iter_mut().zip(successes.par_iter_mut()))
            .enumerate()
            .try_for_each(|(i, (((slot, a), s), (r, ok)))| {
                let g = &goals[i * gd..(i + 1) * gd];
                let out = slot.env.step(a, g, s)?;
                *r = out.reward;
                *ok = if out.success { 1.0 } else { 0.0 };
                Ok(())
            })
    }

    /// Mutable access to environment `i` (for resets to chosen states).
    pub fn env_mut(&mut self, i: usize) -> &mut dyn Env {
        self.slots[i].env.as_mut()
    }
}
