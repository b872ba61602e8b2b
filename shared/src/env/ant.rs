//! `ant`: a rapier3d multibody quadruped modelled on gymnasium's `ant.xml`.
//!
//! Torso sphere (r 0.25) with four legs, each a hip hinge about z (±30°) and an ankle hinge
//! (30°–70° in magnitude), capsules of radius 0.08, density 5, joint armature 1 and damping 1,
//! torque actuators with gear 150 and control range ±1. Control step 0.05 s = 5 × 0.01 s, one solver
//! substep each (feet sink through the floor at larger contact steps). Only the floor touches the
//! body, as in ant.xml. Rapier limits are hard, so starts are gym's in-range
//! `init_qpos` (ankles at ±1 rad) rather than MuJoCo's soft-limit zero pose.
//!
//! State (15-D): torso xyz, torso orientation quaternion (w, x, y, z), then the eight joint angles
//! in gym's `qpos` order (hip 1, ankle 1, …, hip 4, ankle 4). The action uses the same joint order
//! (gym's actuator list starts at leg 4; we keep one order for state and action).

use super::physics::WorldSnapshot;
use super::{apply_common, check_state, Env, EnvConfig, EnvError, EnvSpec, Start};
use crate::rng::Rng;
use rapier3d::prelude::*;

/// Torque per unit action (N·m), ant.xml's `gear="150"`.
pub const GEAR: f32 = 150.0;
/// Physics step (s).
pub const DT: f32 = 0.01;
/// Physics steps per control step.
pub const FRAMES: usize = 5;
/// Solver substeps per physics step: 1, so a substep is MuJoCo's 10 ms timestep. rapier rebuilds
/// the dense multibody mass matrix at every substep, which dominated the Ant's profile. Measured
/// with `arcrl bench envs --only ant` (3 s, other runs beside it) and the random-torque test
/// (`ant_random_torques_stay_physical`: deepest penetration, worst joint-limit overshoot):
///   2 substeps (before)                         2.31 k steps/s   1.3 cm   3.5°
///   1 substep (chosen)                          3.86 k           2.1 cm   7.4°
///   1 substep, 2 / 4 PGS iterations             2.71 k / 2.37 k  3.2 / 4.1 cm   7.0 / 7.7°
///   one 0.05 s step of 5 substeps (1 collision pass)  3.73 k     24 cm: the feet sink
/// MuJoCo's own Ant (ant.xml, soft limits) overshoots its joint limits by 8.5° under the same
/// random torques (`deploy/bench/mujoco_ant.py`'s protocol).
pub const SOLVER_SUBSTEPS: usize = 1;
/// Torso height at the start (m), as gym's init_qpos.
pub const START_HEIGHT: f32 = 0.75;
/// Joint armature (kg·m²), ant.xml default.
pub const ARMATURE: f32 = 1.0;
/// Joint damping (N·m·s/rad), ant.xml default.
pub const DAMPING: f32 = 1.0;
/// Side of the square (m) the torso's centre starts and goals lie in by default: the paper's
/// "2 × 2 meter square". With ε = 1 in ‖·‖∞, about 9/16 of start/goal pairs are within ε at the
/// start (`ant_paper_starts_and_goals_are_uniform_in_the_square` measures it).
pub const REGION_SIDE: f32 = 2.0;
/// The wider square of the `ant-5m` preset and of the downstream layouts (waypoints, the car's
/// reach-while-avoid scale) that were laid out around it (m).
pub const WIDE_REGION_SIDE: f32 = 5.0;
/// Gym's start noise: U(−0.1, 0.1) added to every `qpos` coordinate.
const START_NOISE: f32 = 0.1;

/// Torso height of goal states (m): standing on the floor.
pub const GOAL_HEIGHT: f32 = 0.55;

const CAPSULE_RADIUS: f32 = 0.08;

/// ant.xml's body geoms have `conaffinity="0"`: only the floor touches the body, never the body
/// itself. The same filter here keeps the broad and narrow phases to the foot–floor pairs.
const BODY_GROUPS: InteractionGroups =
    InteractionGroups::new(Group::GROUP_1, Group::GROUP_2, InteractionTestMode::And);
/// The floor's side of [`BODY_GROUPS`].
const FLOOR_GROUPS: InteractionGroups =
    InteractionGroups::new(Group::GROUP_2, Group::GROUP_1, InteractionTestMode::And);
const DEG: f32 = std::f32::consts::PI / 180.0;

/// One leg of ant.xml: horizontal direction of the leg and sign of its ankle range/start.
struct LegDef {
    dir: (f32, f32),
    ankle_axis: (f32, f32),
    ankle_sign: f32,
}

/// Legs 1–4 of ant.xml in qpos order: front-left, front-right, back, right-back.
const LEGS: [LegDef; 4] = [
    LegDef { dir: (1.0, 1.0), ankle_axis: (-1.0, 1.0), ankle_sign: 1.0 },
    LegDef { dir: (-1.0, 1.0), ankle_axis: (1.0, 1.0), ankle_sign: -1.0 },
    LegDef { dir: (-1.0, -1.0), ankle_axis: (-1.0, 1.0), ankle_sign: -1.0 },
    LegDef { dir: (1.0, -1.0), ankle_axis: (1.0, 1.0), ankle_sign: 1.0 },
];

/// Joint limits (rad) of joint `k` in qpos order.
pub fn joint_limits(k: usize) -> (f32, f32) {
    let leg = &LEGS[k / 2];
    if k.is_multiple_of(2) {
        (-30.0 * DEG, 30.0 * DEG)
    } else if leg.ankle_sign > 0.0 {
        (30.0 * DEG, 70.0 * DEG)
    } else {
        (-70.0 * DEG, -30.0 * DEG)
    }
}

/// Gym's init_qpos joint angles: hips 0, ankles ±1 rad.
pub fn init_joint_angles() -> [f32; 8] {
    let mut q = [0.0; 8];
    for (l, leg) in LEGS.iter().enumerate() {
        q[2 * l + 1] = leg.ankle_sign;
    }
    q
}

/// The quadruped.
pub struct Ant {
    spec: EnvSpec,
    world: PhysicsWorld,
    initial: WorldSnapshot,
    torso: RigidBodyHandle,
    /// Half-side of the region square (m).
    half: f32,
    /// Where episodes start.
    start: Start,
    /// Multibody joint handle and (child, parent) body of each actuated joint, qpos order.
    joints: Vec<(MultibodyJointHandle, RigidBodyHandle, RigidBodyHandle)>,
    /// The far end of each joint's child limb, in the limb's own frame (its capsule runs from the
    /// body's origin to there).
    limb_ends: Vec<Vector>,
}

/// An undamped dynamic body at `at` (ant.xml's bodies have no damping of their own).
fn free_body(at: Vector) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic().translation(at).linear_damping(0.0).angular_damping(0.0).can_sleep(false)
}

/// A leg segment: a body at `at` with a capsule from there to `at + end`.
fn insert_limb(
    world: &mut PhysicsWorld,
    at: Vector,
    end: Vector,
    groups: InteractionGroups,
) -> RigidBodyHandle {
    let body = world.insert_body(free_body(at));
    world.insert_collider(
        ColliderBuilder::capsule_from_endpoints(Vector::ZERO, end, CAPSULE_RADIUS)
            .density(5.0)
            .friction(1.0)
            .collision_groups(groups),
        Some(body),
    );
    body
}

impl Ant {
    /// The Ant on a flat floor.
    pub fn new(config: &EnvConfig) -> Result<Self, EnvError> {
        let mut spec = EnvSpec {
            name: "ant",
            state_dim: 15,
            action_dim: 8,
            goal_dim: 15,
            action_low: vec![-1.0; 8],
            action_high: vec![1.0; 8],
            horizon: 200,
            epsilon: 1.0,
            choices: None,
        };
        apply_common(&mut spec, config)?;
        let half = super::region_side("ant", config, REGION_SIDE)? / 2.0;
        let start = config.start.unwrap_or(Start::Region);
        let substeps = config.solver_substeps.unwrap_or(SOLVER_SUBSTEPS);
        if substeps == 0 {
            return Err(EnvError::Config {
                env: "ant",
                key: "solver_substeps",
                reason: "must be at least 1".into(),
            });
        }
        // Self-contacts: every part against every other part and the floor (rapier's default).
        let (body_groups, floor_groups) = if config.self_contacts.unwrap_or(false) {
            (InteractionGroups::all(), InteractionGroups::all())
        } else {
            (BODY_GROUPS, FLOOR_GROUPS)
        };
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = DT;
        world.integration_parameters.num_solver_iterations = substeps;
        world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.5)),
            ColliderBuilder::cuboid(50.0, 50.0, 0.5).friction(1.0).collision_groups(floor_groups),
        );
        let torso = world.insert_body(free_body(Vector::new(0.0, 0.0, START_HEIGHT)));
        world.insert_collider(
            ColliderBuilder::ball(0.25).density(5.0).collision_groups(body_groups),
            Some(torso),
        );
        let init = init_joint_angles();
        let mut joints = Vec::new();
        let mut limb_ends = Vec::new();
        for leg in &LEGS {
            let (dx, dy) = (0.2 * leg.dir.0, 0.2 * leg.dir.1);
            // ant.xml's "aux" capsule is fixed to the torso.
            world.insert_collider(
                ColliderBuilder::capsule_from_endpoints(
                    Vector::ZERO,
                    Vector::new(dx, dy, 0.0),
                    CAPSULE_RADIUS,
                )
                .density(5.0)
                .collision_groups(body_groups),
                Some(torso),
            );
            let hip_at = Vector::new(dx, dy, START_HEIGHT);
            let thigh = insert_limb(&mut world, hip_at, Vector::new(dx, dy, 0.0), body_groups);
            let hip = RevoluteJointBuilder::new(Vector::Z)
                .local_anchor1(Vector::new(dx, dy, 0.0))
                .local_anchor2(Vector::ZERO)
                .limits([-30.0 * DEG, 30.0 * DEG])
                .contacts_enabled(false);
            let hh = world.multibody_joints.insert(torso, thigh, hip, true).expect("tree");
            joints.push((hh, thigh, torso));
            limb_ends.push(Vector::new(dx, dy, 0.0));

            let ankle_at = hip_at + Vector::new(dx, dy, 0.0);
            let shin = insert_limb(&mut world, ankle_at, Vector::new(2.0 * dx, 2.0 * dy, 0.0), body_groups);
            let axis = Vector::new(leg.ankle_axis.0, leg.ankle_axis.1, 0.0).normalize();
            let (lo, hi) =
                if leg.ankle_sign > 0.0 { (30.0 * DEG, 70.0 * DEG) } else { (-70.0 * DEG, -30.0 * DEG) };
            let ankle = RevoluteJointBuilder::new(axis)
                .local_anchor1(Vector::new(dx, dy, 0.0))
                .local_anchor2(Vector::ZERO)
                .limits([lo, hi])
                .contacts_enabled(false);
            let ah = world.multibody_joints.insert(thigh, shin, ankle, true).expect("tree");
            joints.push((ah, shin, thigh));
            limb_ends.push(Vector::new(2.0 * dx, 2.0 * dy, 0.0));
        }
        {
            let (mb, _) = world.multibody_joints.get_mut(joints[0].0).expect("ant multibody");
            let ndofs = mb.ndofs();
            debug_assert_eq!(ndofs, 14);
            // Free root: no damping (rapier would apply its default 0.1); joints: ant.xml defaults.
            for d in 0..6 {
                mb.damping_mut()[d] = 0.0;
            }
            for d in 6..ndofs {
                mb.armature_mut()[d] = ARMATURE;
                mb.damping_mut()[d] = DAMPING;
            }
            // Move the legs into gym's init_qpos (ankles at ±1 rad, inside the hard limits).
            let mut disp = vec![0.0; ndofs];
            disp[6..].copy_from_slice(&init);
            mb.apply_displacements(&disp);
            mb.forward_kinematics(&world.bodies, true);
            mb.update_rigid_bodies(&mut world.bodies, false);
        }
        let initial = WorldSnapshot::take(&world);
        Ok(Self { spec, world, initial, torso, half, start, joints, limb_ends })
    }

    /// Every leg segment (thigh, shin) of the current pose projected on the floor, (x, y) of
    /// each end: what a top-down drawing of the body shows.
    pub fn limbs(&self) -> Vec<[[f32; 2]; 2]> {
        self.joints
            .iter()
            .zip(&self.limb_ends)
            .map(|(&(_, limb, _), &end)| {
                let pose = self.world.bodies[limb].position();
                let (a, b) = (pose.translation, pose.translation + pose.rotation * end);
                [[a.x, a.y], [b.x, b.y]]
            })
            .collect()
    }

    /// The eight joint angles (rad), qpos order.
    pub fn joint_angles(&self) -> [f32; 8] {
        let mut q = [0.0; 8];
        for (k, (h, _, _)) in self.joints.iter().enumerate() {
            let (mb, link) = self.world.multibody_joints.get(*h).expect("ant multibody");
            q[k] = mb.link(link).expect("link").joint.coords()[3];
        }
        q
    }

    /// Lowest point of any leg or torso collider above the floor (m); negative = penetration.
    pub fn lowest_point(&self) -> f32 {
        self.world
            .colliders
            .iter()
            .filter(|(_, c)| c.parent().is_some_and(|p| self.world.bodies[p].is_dynamic()))
            .map(|(_, c)| c.compute_aabb().mins.z)
            .fold(f32::INFINITY, f32::min)
    }

    fn place(&mut self, pos: [f32; 3], quat_wxyz: [f32; 4], angles: &[f32]) {
        self.initial.restore(&mut self.world);
        let (mb, _) = self.world.multibody_joints.get_mut(self.joints[0].0).expect("ant multibody");
        let init = init_joint_angles();
        let mut disp = [0.0f32; 14];
        for k in 0..8 {
            disp[6 + k] = angles[k] - init[k];
        }
        mb.apply_displacements(&disp);
        let q = Rotation::from_xyzw(quat_wxyz[1], quat_wxyz[2], quat_wxyz[3], quat_wxyz[0]).normalize();
        let pose = Pose::from_parts(Vector::new(pos[0], pos[1], pos[2]), q);
        self.world.bodies[self.torso].set_position(pose, true);
        mb.forward_kinematics(&self.world.bodies, true);
        mb.update_rigid_bodies(&mut self.world.bodies, false);
    }
}

impl Env for Ant {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The torso centre, the paper's "centre of mass" of the Ant for shaping.
    fn com_dims(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }

    fn limbs_at(&mut self, state: &[f32]) -> Option<Vec<[[f32; 2]; 2]>> {
        self.reset_to(state).ok()?;
        Some(self.limbs())
    }

    /// `Start::Region` (the paper's arbitrary starts): the torso's centre uniform in the region
    /// square, every other `qpos` coordinate gym's init_qpos plus gym's U(−0.1, 0.1) noise (height,
    /// quaternion, then normalised, and joints, kept in range). `Start::Origin`: gym's start at the
    /// origin, upright, with the noise on the joints only.
    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        let mut q = init_joint_angles();
        for (k, a) in q.iter_mut().enumerate() {
            let (lo, hi) = joint_limits(k);
            *a = (*a + rng.range(-START_NOISE, START_NOISE)).clamp(lo, hi);
        }
        match self.start {
            Start::Origin => self.place([0.0, 0.0, START_HEIGHT], [1.0, 0.0, 0.0, 0.0], &q),
            Start::Region => {
                let xy = [rng.range(-self.half, self.half), rng.range(-self.half, self.half)];
                let z = START_HEIGHT + rng.range(-START_NOISE, START_NOISE);
                let quat = [1.0, 0.0, 0.0, 0.0].map(|c: f32| c + rng.range(-START_NOISE, START_NOISE));
                self.place([xy[0], xy[1], z], quat, &q);
            }
        }
        self.state(state);
    }

    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        check_state(&self.spec, state)?;
        let qn = state[3..7].iter().map(|x| x * x).sum::<f32>().sqrt();
        if (qn - 1.0).abs() > 1e-2 {
            return Err(EnvError::InvalidState {
                env: self.spec.name,
                reason: format!("torso quaternion must have unit norm, got {qn}"),
            });
        }
        let mut angles = [0.0f32; 8];
        for k in 0..8 {
            let (lo, hi) = joint_limits(k);
            // Rapier's hard limits still let a joint overshoot slightly under load: accept a state
            // that reached within 5° of a limit and clamp it in.
            let slack = 5.0 * DEG;
            angles[k] = state[7 + k].clamp(lo, hi);
            if state[7 + k] < lo - slack || state[7 + k] > hi + slack {
                return Err(EnvError::InvalidState {
                    env: self.spec.name,
                    reason: format!("joint {k} angle {} outside its limits [{lo}, {hi}]", state[7 + k]),
                });
            }
        }
        self.place([state[0], state[1], state[2]], [state[3], state[4], state[5], state[6]], &angles);
        Ok(())
    }

    fn state(&self, out: &mut [f32]) {
        let body = &self.world.bodies[self.torso];
        let p = body.translation();
        let r = body.rotation();
        out[..7].copy_from_slice(&[p.x, p.y, p.z, r.w, r.x, r.y, r.z]);
        out[7..15].copy_from_slice(&self.joint_angles());
    }

    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        for _ in 0..FRAMES {
            // User torques persist in rapier: set them afresh each substep.
            for (k, &(h, child, parent)) in self.joints.iter().enumerate() {
                let (mb, link) = self.world.multibody_joints.get(h).expect("ant multibody");
                let l = mb.link(link).expect("link");
                // Joint axis in world frame: the joint's local frame x axis on the parent side.
                let frame1 = l.joint.data.local_frame1;
                let parent_rot = self.world.bodies[parent].rotation();
                let axis = (*parent_rot * frame1.rotation) * Vector::X;
                let tau = axis * (GEAR * action[k]);
                self.world.bodies[child].add_torque(tau, true);
                self.world.bodies[parent].add_torque(-tau, true);
            }
            self.world.step();
            for &(_, child, _) in &self.joints {
                self.world.bodies[child].reset_torques(false);
            }
            self.world.bodies[self.torso].reset_torques(false);
        }
        self.state(next_state);
        0.0
    }

    /// Standing, upright, joints at init_qpos: the goal distribution's centre (the heading is
    /// not commanded: every learned goal has the upright torso).
    fn goal_at(&self, xy: [f32; 2], _heading: f32, goal: &mut [f32]) -> bool {
        goal[..3].copy_from_slice(&[xy[0], xy[1], GOAL_HEIGHT]);
        goal[3..7].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
        goal[7..15].copy_from_slice(&init_joint_angles());
        true
    }

    /// Torso anywhere in the region square (2 × 2 m by default) at standing height, upright,
    /// joints near init_qpos.
    fn sample_goal(&mut self, rng: &mut Rng, goal: &mut [f32]) {
        goal[0] = rng.range(-self.half, self.half);
        goal[1] = rng.range(-self.half, self.half);
        goal[2] = GOAL_HEIGHT;
        goal[3..7].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
        let q = init_joint_angles();
        for k in 0..8 {
            let (lo, hi) = joint_limits(k);
            goal[7 + k] = (q[k] + rng.range(-0.2, 0.2)).clamp(lo, hi);
        }
    }
}
