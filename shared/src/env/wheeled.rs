//! `wheeled` and `wheeled-rooms`: a rapier3d differential-drive car in a 3 × 3 m region.
//!
//! A multibody: the chassis is the free root, two ball wheels hang on revolute joints with stiff
//! velocity motors (the action is the pair of wheel velocities), and two frictionless casters sit
//! 2 mm above the ground so they only catch a tipping car and never take the load off the wheels.
//! State (6-D): x, y, cos θ, sin θ, forward speed, yaw rate. Control step 0.05 s = 2 × 0.025 s.

use super::nav2d::{layout_blocks, Layout};
use super::physics::WorldSnapshot;
use super::{apply_common, check_state, region_side, Env, EnvConfig, EnvError, EnvSpec};
use crate::rng::Rng;
use rapier3d::prelude::*;

/// Default region side (m).
pub const DEFAULT_REGION: f32 = 3.0;
/// Wheel radius (m).
pub const WHEEL_RADIUS: f32 = 0.1;
/// Half the distance between the wheels (m).
pub const HALF_TRACK: f32 = 0.2;
/// Wheel speed at action ±1 (rad/s): 1 m/s ground speed.
pub const MAX_WHEEL_SPEED: f32 = 10.0;
/// Physics step (s).
pub const DT: f32 = 0.025;
/// Physics steps per control step.
pub const FRAMES: usize = 2;
/// Velocity-motor gain; multibody motors need stiff gains to track.
pub const MOTOR_GAIN: f32 = 1.0e4;

/// The differential-drive car.
pub struct Wheeled {
    spec: EnvSpec,
    half: f32,
    rooms: bool,
    world: PhysicsWorld,
    initial: WorldSnapshot,
    chassis: RigidBodyHandle,
    wheels: [MultibodyJointHandle; 2],
}

impl Wheeled {
    /// The open region (`rooms = false`) or the four-rooms layout.
    pub fn new(rooms: bool, config: &EnvConfig) -> Result<Self, EnvError> {
        let name = if rooms { "wheeled-rooms" } else { "wheeled" };
        let side = region_side(name, config, DEFAULT_REGION)?;
        let mut spec = EnvSpec {
            name,
            state_dim: 6,
            action_dim: 2,
            goal_dim: 6,
            action_low: vec![-1.0; 2],
            action_high: vec![1.0; 2],
            horizon: 100,
            epsilon: 0.5,
            choices: None,
        };
        apply_common(&mut spec, config)?;
        let half = side / 2.0;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = DT;
        world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.1)),
            ColliderBuilder::cuboid(half + 1.0, half + 1.0, 0.1).friction(1.0),
        );
        // Boundary walls, and the rooms' inner walls, as tall fixed blocks.
        let mut blocks = vec![];
        let w = 0.1;
        for s in [-1.0f32, 1.0] {
            blocks.push((s * (half + w), 0.0, w, half + 2.0 * w));
            blocks.push((0.0, s * (half + w), half + 2.0 * w, w));
        }
        if rooms {
            for b in layout_blocks(Layout::Rooms, half, 0.0) {
                blocks.push((
                    (b.x0 + b.x1) / 2.0,
                    (b.y0 + b.y1) / 2.0,
                    (b.x1 - b.x0) / 2.0,
                    (b.y1 - b.y0) / 2.0,
                ));
            }
        }
        for (cx, cy, hx, hy) in blocks {
            world.insert(
                RigidBodyBuilder::fixed().translation(Vector::new(cx, cy, 0.25)),
                ColliderBuilder::cuboid(hx, hy, 0.25).friction(0.0),
            );
        }
        let z = WHEEL_RADIUS;
        let chassis = world
            .insert_body(RigidBodyBuilder::dynamic().translation(Vector::new(0.0, 0.0, z)).can_sleep(false));
        world.insert_collider(ColliderBuilder::cuboid(0.2, 0.12, 0.04).density(400.0), Some(chassis));
        for sx in [-0.16f32, 0.16] {
            let caster_r = 0.04;
            world.insert_collider(
                ColliderBuilder::ball(caster_r)
                    .translation(Vector::new(sx, 0.0, -z + caster_r + 0.002))
                    .friction(0.0)
                    .density(100.0),
                Some(chassis),
            );
        }
        let mut wheels = Vec::new();
        for sy in [1.0f32, -1.0] {
            let wheel = world.insert_body(
                RigidBodyBuilder::dynamic()
                    .translation(Vector::new(0.0, sy * HALF_TRACK, z))
                    .can_sleep(false),
            );
            world.insert_collider(
                ColliderBuilder::ball(WHEEL_RADIUS).density(300.0).friction(1.0),
                Some(wheel),
            );
            let joint = RevoluteJointBuilder::new(Vector::Y)
                .local_anchor1(Vector::new(0.0, sy * HALF_TRACK, 0.0))
                .local_anchor2(Vector::ZERO)
                .motor_velocity(0.0, MOTOR_GAIN)
                .motor_max_force(1.0e3)
                .contacts_enabled(false);
            let h =
                world.multibody_joints.insert(chassis, wheel, joint, true).expect("wheel joint forms a tree");
            wheels.push(h);
        }
        let initial = WorldSnapshot::take(&world);
        Ok(Self { spec, half, rooms, world, initial, chassis, wheels: [wheels[0], wheels[1]] })
    }

    /// Whether the chassis centre may be at `(x, y)`: inside the region, clear of every wall.
    pub fn is_free(&self, x: f32, y: f32) -> bool {
        let m = 0.3; // clearance: half the car's diagonal
        if x.abs() > self.half - m || y.abs() > self.half - m {
            return false;
        }
        !self.rooms
            || layout_blocks(Layout::Rooms, self.half, m)
                .iter()
                .all(|b| !(x >= b.x0 && x <= b.x1 && y >= b.y0 && y <= b.y1))
    }

    fn place(&mut self, x: f32, y: f32, theta: f32, speed: f32, yaw_rate: f32) {
        self.initial.restore(&mut self.world);
        let rot = Rotation::from_rotation_z(theta);
        let pose = Pose::from_parts(Vector::new(x, y, WHEEL_RADIUS), rot);
        self.world.bodies[self.chassis].set_position(pose, true);
        let (mb, _) = self.world.multibody_joints.get_mut(self.wheels[0]).expect("car multibody");
        mb.forward_kinematics(&self.world.bodies, true);
        // Free root: generalized velocities 0..3 linear, 3..6 angular (world frame), then wheels.
        let fwd = rot * Vector::X;
        let mut v = mb.generalized_velocity_mut();
        v[0] = fwd.x * speed;
        v[1] = fwd.y * speed;
        v[5] = yaw_rate;
        v[6] = (speed + yaw_rate * HALF_TRACK) / WHEEL_RADIUS;
        v[7] = (speed - yaw_rate * HALF_TRACK) / WHEEL_RADIUS;
        mb.update_rigid_bodies(&mut self.world.bodies, false);
        // Body velocities are only refreshed by the next step: set the chassis's so `state` reads them.
        let body = &mut self.world.bodies[self.chassis];
        body.set_linvel(fwd * speed, true);
        body.set_angvel(Vector::new(0.0, 0.0, yaw_rate), true);
    }
}

impl Env for Wheeled {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The chassis position (the car's mass is almost all chassis).
    fn com_dims(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }

    /// The quadrant of the chassis, in the four-rooms layout.
    fn room_of(&self, state: &[f32]) -> Option<usize> {
        self.rooms.then(|| super::quadrant(state[0], state[1]))
    }

    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        let (x, y) = loop {
            let (x, y) = (rng.range(-self.half, self.half), rng.range(-self.half, self.half));
            if self.is_free(x, y) {
                break (x, y);
            }
        };
        let theta = rng.range(-std::f32::consts::PI, std::f32::consts::PI);
        self.place(x, y, theta, 0.0, 0.0);
        self.state(state);
    }

    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        check_state(&self.spec, state)?;
        if !self.is_free(state[0], state[1]) {
            return Err(EnvError::InvalidState {
                env: self.spec.name,
                reason: format!("car at ({}, {}) overlaps a wall or leaves the region", state[0], state[1]),
            });
        }
        let norm = (state[2] * state[2] + state[3] * state[3]).sqrt();
        if (norm - 1.0).abs() > 1e-2 {
            return Err(EnvError::InvalidState {
                env: self.spec.name,
                reason: format!("(cos θ, sin θ) must have unit norm, got {norm}"),
            });
        }
        self.place(state[0], state[1], state[3].atan2(state[2]), state[4], state[5]);
        Ok(())
    }

    fn state(&self, out: &mut [f32]) {
        let body = &self.world.bodies[self.chassis];
        let p = body.translation();
        let fwd = body.rotation() * Vector::X;
        let norm = (fwd.x * fwd.x + fwd.y * fwd.y).sqrt().max(1e-6);
        let (c, s) = (fwd.x / norm, fwd.y / norm);
        let v = body.linvel();
        out[..6].copy_from_slice(&[p.x, p.y, c, s, v.x * c + v.y * s, body.angvel().z]);
    }

    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        for (k, h) in self.wheels.iter().enumerate() {
            let (mb, link) = self.world.multibody_joints.get_mut(*h).expect("car multibody");
            let joint = &mut mb.link_mut(link).expect("wheel link").joint;
            joint.data.set_motor_velocity(JointAxis::AngX, action[k] * MAX_WHEEL_SPEED, MOTOR_GAIN);
        }
        for _ in 0..FRAMES {
            self.world.step();
        }
        self.state(next_state);
        0.0
    }

    fn goal_at(&self, xy: [f32; 2], heading: f32, goal: &mut [f32]) -> bool {
        goal[..6].copy_from_slice(&[xy[0], xy[1], heading.cos(), heading.sin(), 0.0, 0.0]);
        true
    }

    /// A free position, any heading, at rest.
    fn sample_goal(&mut self, rng: &mut Rng, goal: &mut [f32]) {
        let (x, y) = loop {
            let (x, y) = (rng.range(-self.half, self.half), rng.range(-self.half, self.half));
            if self.is_free(x, y) {
                break (x, y);
            }
        };
        let theta = rng.range(-std::f32::consts::PI, std::f32::consts::PI);
        goal[..6].copy_from_slice(&[x, y, theta.cos(), theta.sin(), 0.0, 0.0]);
    }
}
