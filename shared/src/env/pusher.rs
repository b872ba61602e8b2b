//! `pusher`: an end-effector under 3-D position control pushing a free block on a table (rapier3d).
//!
//! State (6-D): end-effector xyz, block xyz (z up, table top at z = 0). The action is a position
//! increment of the end-effector, `action · MAX_STEP` per control step, clamped to the workspace;
//! the end-effector is a kinematic ball that sweeps smoothly across the physics substeps, so it
//! pushes the block through contacts. The block's yaw and velocity are not in the state (the
//! paper's 6-D choice); friction stops a pushed block within a few steps, so it is nearly Markov.

use super::physics::WorldSnapshot;
use super::{apply_common, check_state, sparse_goal_reward, Env, EnvConfig, EnvError, EnvSpec};
use crate::rng::Rng;
use rapier3d::prelude::*;

/// Half-extent of the square table top (m).
pub const TABLE_HALF: f32 = 1.0;
/// Half-extent of the cubic block (m).
pub const BLOCK_HALF: f32 = 0.1;
/// End-effector ball radius (m).
pub const EE_RADIUS: f32 = 0.05;
/// Highest end-effector centre (m).
pub const EE_MAX_Z: f32 = 0.5;
/// Largest end-effector move per control step (m).
pub const MAX_STEP: f32 = 0.1;
/// Physics substep (s) and substeps per control step: 0.05 s control, contacts at 0.01 s.
pub const DT: f32 = 0.01;
/// Substeps per control step.
pub const FRAMES: usize = 5;
/// Block–table and block–effector friction coefficient.
pub const FRICTION: f32 = 0.5;

/// The pushing task.
pub struct Pusher {
    spec: EnvSpec,
    shaped: bool,
    world: PhysicsWorld,
    initial: WorldSnapshot,
    ee: RigidBodyHandle,
    block: RigidBodyHandle,
}

impl Pusher {
    /// The table scene; `shaped_reward` selects the appendix's shaped GCP reward.
    pub fn new(config: &EnvConfig) -> Result<Self, EnvError> {
        let mut spec = EnvSpec {
            name: "pusher",
            state_dim: 6,
            action_dim: 3,
            goal_dim: 6,
            action_low: vec![-1.0; 3],
            action_high: vec![1.0; 3],
            horizon: 100,
            epsilon: 0.3,
            choices: None,
        };
        apply_common(&mut spec, config)?;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = DT;
        world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.1)),
            ColliderBuilder::cuboid(TABLE_HALF + 0.5, TABLE_HALF + 0.5, 0.1).friction(FRICTION),
        );
        let (block, _) = world.insert(
            RigidBodyBuilder::dynamic().translation(Vector::new(0.0, 0.0, BLOCK_HALF)).can_sleep(false),
            ColliderBuilder::cuboid(BLOCK_HALF, BLOCK_HALF, BLOCK_HALF).density(1000.0).friction(FRICTION),
        );
        let (ee, _) = world.insert(
            RigidBodyBuilder::kinematic_position_based().translation(Vector::new(0.5, 0.0, EE_RADIUS)),
            ColliderBuilder::ball(EE_RADIUS).friction(0.0),
        );
        let initial = WorldSnapshot::take(&world);
        Ok(Self { spec, shaped: config.shaped_reward.unwrap_or(false), world, initial, ee, block })
    }

    fn place(&mut self, ee: [f32; 3], block: [f32; 3]) {
        self.initial.restore(&mut self.world);
        let e = &mut self.world.bodies[self.ee];
        e.set_translation(Vector::new(ee[0], ee[1], ee[2]), true);
        e.set_next_kinematic_translation(Vector::new(ee[0], ee[1], ee[2]));
        let b = &mut self.world.bodies[self.block];
        b.set_translation(Vector::new(block[0], block[1], block[2]), true);
    }

    fn ee_bounds(axis: usize) -> (f32, f32) {
        if axis == 2 {
            (EE_RADIUS, EE_MAX_Z)
        } else {
            (-TABLE_HALF, TABLE_HALF)
        }
    }
}

impl Env for Pusher {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Block near the table centre, end-effector anywhere on the table not touching it.
    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        let block = [rng.range(-0.3, 0.3), rng.range(-0.3, 0.3), BLOCK_HALF];
        let ee = loop {
            let e = [rng.range(-0.8, 0.8), rng.range(-0.8, 0.8), rng.range(EE_RADIUS, 0.3)];
            if (e[0] - block[0]).abs().max((e[1] - block[1]).abs()) > BLOCK_HALF + EE_RADIUS + 0.05 {
                break e;
            }
        };
        self.place(ee, block);
        self.state(state);
    }

    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        check_state(&self.spec, state)?;
        for (axis, &x) in state[..3].iter().enumerate() {
            let (lo, hi) = Self::ee_bounds(axis);
            if x < lo - 1e-4 || x > hi + 1e-4 {
                return Err(EnvError::InvalidState {
                    env: self.spec.name,
                    reason: format!("end-effector axis {axis} = {x} outside [{lo}, {hi}]"),
                });
            }
        }
        if state[3].abs() > TABLE_HALF || state[4].abs() > TABLE_HALF || state[5] < 0.0 {
            return Err(EnvError::InvalidState {
                env: self.spec.name,
                reason: format!("block ({}, {}, {}) is off the table", state[3], state[4], state[5]),
            });
        }
        self.place([state[0], state[1], state[2]], [state[3], state[4], state[5]]);
        Ok(())
    }

    fn state(&self, out: &mut [f32]) {
        let e = self.world.bodies[self.ee].translation();
        let b = self.world.bodies[self.block].translation();
        out[..6].copy_from_slice(&[e.x, e.y, e.z, b.x, b.y, b.z]);
    }

    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        let start = self.world.bodies[self.ee].translation();
        let mut target = [0.0f32; 3];
        for (axis, t) in target.iter_mut().enumerate() {
            let (lo, hi) = Self::ee_bounds(axis);
            *t = (start[axis] + action[axis] * MAX_STEP).clamp(lo, hi);
        }
        for k in 1..=FRAMES {
            let f = k as f32 / FRAMES as f32;
            let p = Vector::new(
                start.x + f * (target[0] - start.x),
                start.y + f * (target[1] - start.y),
                start.z + f * (target[2] - start.z),
            );
            self.world.bodies[self.ee].set_next_kinematic_translation(p);
            self.world.step();
        }
        self.state(next_state);
        0.0
    }

    /// End-effector anywhere in the workspace, block resting anywhere on the inner table.
    fn sample_goal(&mut self, rng: &mut Rng, goal: &mut [f32]) {
        goal[0] = rng.range(-0.8, 0.8);
        goal[1] = rng.range(-0.8, 0.8);
        goal[2] = rng.range(EE_RADIUS, 0.3);
        goal[3] = rng.range(-0.6, 0.6);
        goal[4] = rng.range(-0.6, 0.6);
        goal[5] = BLOCK_HALF;
    }

    /// The sparse reward, or with `shaped_reward` the appendix's `r_sparse − ‖h−o‖ − 2‖o−o_g‖`.
    fn goal_reward(&self, state: &[f32], goal: &[f32]) -> f32 {
        let sparse = sparse_goal_reward(state, goal, self.spec.epsilon);
        if !self.shaped {
            return sparse;
        }
        let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt();
        sparse - dist(&state[0..3], &state[3..6]) - 2.0 * dist(&state[3..6], &goal[3..6])
    }
}
