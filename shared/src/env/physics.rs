//! Helpers shared by the rapier3d environments.

use rapier3d::prelude::*;

/// Everything in a [`PhysicsWorld`] that evolves, cloned so a reset is a few `clone_from`s (µs)
/// and rollouts after a restore are bitwise identical to rollouts from the original state.
#[derive(Clone)]
pub struct WorldSnapshot {
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
}

impl WorldSnapshot {
    /// Captures the evolving state of `world`.
    pub fn take(world: &PhysicsWorld) -> Self {
        Self {
            islands: world.islands.clone(),
            broad_phase: world.broad_phase.clone(),
            narrow_phase: world.narrow_phase.clone(),
            bodies: world.bodies.clone(),
            colliders: world.colliders.clone(),
            impulse_joints: world.impulse_joints.clone(),
            multibody_joints: world.multibody_joints.clone(),
        }
    }

    /// Puts `world` back into the captured state, reusing its allocations.
    pub fn restore(&self, world: &mut PhysicsWorld) {
        world.islands.clone_from(&self.islands);
        world.broad_phase.clone_from(&self.broad_phase);
        world.narrow_phase.clone_from(&self.narrow_phase);
        world.bodies.clone_from(&self.bodies);
        world.colliders.clone_from(&self.colliders);
        world.impulse_joints.clone_from(&self.impulse_joints);
        world.multibody_joints.clone_from(&self.multibody_joints);
    }
}
