//! The hierarchical tasks of the paper's §6.7 (appendix A.5–A.6): a fixed sequence of
//! [`CHECKPOINTS`] checkpoints, +1 for reaching the current one, which then advances.
//!
//! - **Waypoints** (A.5): 50 target positions drawn once (fixed seed) from the base environment's
//!   goal distribution; reached within the paper's 0.5 m. The paper's body, the Ant, keeps the
//!   paper's radius whatever its goal square (its GCP reaches goals to ε = 1 m, the paper's too);
//!   the point and the car, whose whole task is laid out in a smaller square, get the radius
//!   scaled with that square against the paper's 8 m (0.125 m in nav2d's 2 m, 0.1875 m in the
//!   car's 3 m).
//! - **Room sequence** (A.6): 50 rooms of the four-rooms layouts, never the same room twice in a
//!   row, drawn once; +1 on entering the current room from another.
//!
//! The state is the base's state followed by a one-hot of the current checkpoint (all zeros once
//! the last one is reached), the high-level input the paper gives its policies; the task has no
//! goal, so a flat policy on this state with the task's sparse reward is the paper's flat-TRPO
//! baseline, and the base part of the state is what a commanded GCP reads ([`super::commanded`]).

use super::{check_state, Env, EnvError, EnvSpec};
use crate::rng::Rng;

/// Checkpoints per task (the paper's 50), and the width of the one-hot in the state.
pub const CHECKPOINTS: usize = 50;
/// Waypoint radius in the paper's square (m).
const WAYPOINT_RADIUS: f32 = 0.5;
/// Side of the paper's waypoint square (m).
const WAYPOINT_SQUARE: f32 = 8.0;
/// Seed of the fixed checkpoint sequences: every run, process and evaluation sees the same task.
const SEQUENCE_SEED: u64 = 0x5e9_7a5c;

/// What the checkpoints are.
#[derive(Debug, Clone, PartialEq)]
pub enum Checkpoints {
    /// Positions (x, y) of the centre of mass, reached within `radius` metres.
    Waypoints {
        /// The fixed positions.
        points: Vec<[f32; 2]>,
        /// Success radius (m).
        radius: f32,
    },
    /// Rooms (the base's [`Env::room_of`] labels), entered from another room.
    Rooms(Vec<usize>),
}

/// A base environment with a fixed sequence of checkpoints to visit.
pub struct Sequence {
    base: Box<dyn Env>,
    spec: EnvSpec,
    checkpoints: Checkpoints,
    /// Index of the current checkpoint (`CHECKPOINTS` = all reached).
    current: usize,
    com: [usize; 2],
    /// The base state before a step (kept to avoid an allocation per step).
    before: Vec<f32>,
}

/// The side (m) of the square the goals of base environment `env` are drawn in.
fn goal_square(env: &str, region: Option<f32>) -> Result<f32, EnvError> {
    let default = match env {
        "nav2d-wall" | "nav2d-rooms" => 2.0,
        "wheeled" | "wheeled-rooms" => 3.0,
        "ant" => super::ant::WIDE_REGION_SIDE,
        _ => {
            return Err(EnvError::Config {
                env: "sequence",
                key: "task",
                reason: format!("waypoints are defined for nav2d, wheeled and ant, not {env}"),
            })
        }
    };
    Ok(region.unwrap_or(default))
}

impl Sequence {
    /// Waypoints on `base` (whose goal square has side `square` metres).
    pub fn waypoints(mut base: Box<dyn Env>, region: Option<f32>) -> Result<Self, EnvError> {
        let square = goal_square(base.spec().name, region)?;
        let com = Self::com_of(base.as_ref())?;
        let mut rng = Rng::new(SEQUENCE_SEED);
        let mut goal = vec![0.0; base.spec().goal_dim];
        let points = (0..CHECKPOINTS)
            .map(|_| {
                base.sample_goal(&mut rng, &mut goal);
                [goal[com[0]], goal[com[1]]]
            })
            .collect();
        let radius = match base.spec().name {
            "ant" => WAYPOINT_RADIUS,
            _ => WAYPOINT_RADIUS * square / WAYPOINT_SQUARE,
        };
        Self::new(base, Checkpoints::Waypoints { points, radius }, com)
    }

    /// A room sequence on a four-rooms `base`.
    pub fn rooms(base: Box<dyn Env>) -> Result<Self, EnvError> {
        let mut probe = vec![0.0; base.spec().state_dim];
        base.state(&mut probe);
        if base.room_of(&probe).is_none() {
            return Err(EnvError::Config {
                env: base.spec().name,
                key: "task",
                reason: "room-sequence needs a four-rooms layout (nav2d-rooms, wheeled-rooms)".into(),
            });
        }
        let com = Self::com_of(base.as_ref())?;
        let mut rng = Rng::new(SEQUENCE_SEED);
        let mut rooms = vec![rng.below(4)];
        while rooms.len() < CHECKPOINTS {
            // Uniform over the three other rooms.
            let last = *rooms.last().unwrap();
            rooms.push((last + 1 + rng.below(3)) % 4);
        }
        Self::new(base, Checkpoints::Rooms(rooms), com)
    }

    fn com_of(base: &dyn Env) -> Result<[usize; 2], EnvError> {
        base.com_dims().ok_or_else(|| EnvError::Config {
            env: base.spec().name,
            key: "task",
            reason: "this environment has no centre-of-mass position to visit checkpoints with".into(),
        })
    }

    fn new(base: Box<dyn Env>, checkpoints: Checkpoints, com: [usize; 2]) -> Result<Self, EnvError> {
        let b = base.spec();
        if b.goal_dim != b.state_dim {
            return Err(EnvError::Config {
                env: b.name,
                key: "task",
                reason: "the sequence tasks wrap a goal-reaching environment".into(),
            });
        }
        let spec = EnvSpec { state_dim: b.state_dim + CHECKPOINTS, goal_dim: 0, ..b.clone() };
        let before = vec![0.0; b.state_dim];
        Ok(Self { base, spec, checkpoints, current: 0, com, before })
    }

    /// The fixed checkpoints.
    pub fn checkpoints(&self) -> &Checkpoints {
        &self.checkpoints
    }

    /// Dimension of the base environment's state (the first part of this task's state).
    pub fn base_state_dim(&self) -> usize {
        self.spec.state_dim - CHECKPOINTS
    }

    /// Whether moving from base state `from` to `to` reaches checkpoint `index`.
    fn reaches(&self, index: usize, from: &[f32], to: &[f32]) -> bool {
        match &self.checkpoints {
            Checkpoints::Waypoints { points, radius } => {
                let [x, y] = points[index];
                let (dx, dy) = (to[self.com[0]] - x, to[self.com[1]] - y);
                dx * dx + dy * dy < radius * radius
            }
            Checkpoints::Rooms(rooms) => {
                let target = Some(rooms[index]);
                self.base.room_of(to) == target && self.base.room_of(from) != target
            }
        }
    }

    fn write_one_hot(&self, out: &mut [f32]) {
        let hot = &mut out[self.base_state_dim()..];
        hot.iter_mut().for_each(|h| *h = 0.0);
        if self.current < CHECKPOINTS {
            hot[self.current] = 1.0;
        }
    }
}

impl Env for Sequence {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        let bd = self.base_state_dim();
        self.base.reset(rng, &mut state[..bd]);
        self.current = 0;
        self.write_one_hot(state);
    }

    /// The base part as the base takes it; the one-hot must hold one 1 (or be all zeros: done).
    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        check_state(&self.spec, state)?;
        let bd = self.base_state_dim();
        let hot = &state[bd..];
        let ones: Vec<usize> = (0..CHECKPOINTS).filter(|&i| hot[i] == 1.0).collect();
        let valid = hot.iter().all(|&h| h == 0.0 || h == 1.0) && ones.len() <= 1;
        if !valid {
            return Err(EnvError::InvalidState {
                env: self.spec.name,
                reason: "the checkpoint part of the state must be a one-hot (or all zeros)".into(),
            });
        }
        self.base.reset_to(&state[..bd])?;
        self.current = ones.first().copied().unwrap_or(CHECKPOINTS);
        Ok(())
    }

    fn state(&self, out: &mut [f32]) {
        let bd = self.base_state_dim();
        self.base.state(&mut out[..bd]);
        self.write_one_hot(out);
    }

    /// +1 when the step reaches the current checkpoint, which then advances.
    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        let bd = self.base_state_dim();
        self.base.state(&mut self.before);
        let mut reward = self.base.advance(action, &mut next_state[..bd]);
        if self.current < CHECKPOINTS && self.reaches(self.current, &self.before, &next_state[..bd]) {
            reward += 1.0;
            self.current += 1;
        }
        self.write_one_hot(next_state);
        reward
    }

    /// No goal: the checkpoints are the task.
    fn sample_goal(&mut self, _rng: &mut Rng, _goal: &mut [f32]) {}

    fn com_dims(&self) -> Option<[usize; 2]> {
        Some(self.com)
    }

    fn limbs_at(&mut self, state: &[f32]) -> Option<Vec<[[f32; 2]; 2]>> {
        let bd = self.base_state_dim();
        self.base.limbs_at(&state[..bd])
    }

    fn room_of(&self, state: &[f32]) -> Option<usize> {
        self.base.room_of(&state[..self.base_state_dim()])
    }

    fn goal_reward(&self, _state: &[f32], _goal: &[f32]) -> f32 {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{make_env, EnvConfig, Task};

    fn task(env: &str, task: Task) -> Box<dyn Env> {
        make_env(env, &EnvConfig { task: Some(task), ..Default::default() }).unwrap()
    }

    #[test]
    fn waypoints_are_fixed_reachable_and_scaled_to_the_region() {
        let a = Sequence::waypoints(make_env("nav2d-wall", &EnvConfig::default()).unwrap(), None).unwrap();
        let b = Sequence::waypoints(make_env("nav2d-wall", &EnvConfig::default()).unwrap(), None).unwrap();
        assert_eq!(a.checkpoints(), b.checkpoints());
        let Checkpoints::Waypoints { points, radius } = a.checkpoints() else { panic!("waypoints") };
        assert_eq!(points.len(), CHECKPOINTS);
        assert!((radius - 0.125).abs() < 1e-6);
        assert!(points.iter().all(|p| p[0].abs() <= 1.0 && p[1].abs() <= 1.0));
        // The paper's own body keeps the paper's radius.
        let ant = Sequence::waypoints(make_env("ant", &EnvConfig::default()).unwrap(), None).unwrap();
        let Checkpoints::Waypoints { radius, .. } = ant.checkpoints() else { panic!("waypoints") };
        assert_eq!(*radius, 0.5);
        assert_eq!(a.spec().state_dim, 2 + CHECKPOINTS);
        assert_eq!(a.spec().goal_dim, 0);
    }

    #[test]
    fn reaching_the_current_waypoint_pays_one_and_advances_the_one_hot() {
        let mut env =
            Sequence::waypoints(make_env("nav2d-wall", &EnvConfig::default()).unwrap(), None).unwrap();
        let Checkpoints::Waypoints { points, radius } = env.checkpoints().clone() else {
            panic!("waypoints")
        };
        let mut state = vec![0.0; 2 + CHECKPOINTS];
        env.reset(&mut Rng::new(1), &mut state);
        assert_eq!((state[2], state[2..].iter().sum::<f32>()), (1.0, 1.0));
        // On the first waypoint: one step there pays 1 and moves the one-hot on.
        state[..2].copy_from_slice(&points[0]);
        env.reset_to(&state).unwrap();
        let mut next = state.clone();
        assert_eq!(env.step(&[0.0, 0.0], &[], &mut next).unwrap().reward, 1.0);
        assert_eq!((next[2], next[3]), (0.0, 1.0), "the one-hot moved to the second waypoint");
        // Staying pays nothing more: the second waypoint is elsewhere.
        let d = ((points[1][0] - points[0][0]).powi(2) + (points[1][1] - points[0][1]).powi(2)).sqrt();
        assert!(d > radius);
        assert_eq!(env.step(&[0.0, 0.0], &[], &mut next).unwrap().reward, 0.0);
    }

    #[test]
    fn room_sequences_never_repeat_a_room_and_pay_on_entering() {
        let mut env = Sequence::rooms(make_env("nav2d-rooms", &EnvConfig::default()).unwrap()).unwrap();
        let Checkpoints::Rooms(rooms) = env.checkpoints().clone() else { panic!("rooms") };
        assert_eq!(rooms.len(), CHECKPOINTS);
        assert!(rooms.windows(2).all(|w| w[0] != w[1]) && rooms.iter().all(|&r| r < 4));
        let centre = |r: usize| [if r % 2 == 1 { 0.5 } else { -0.5 }, if r >= 2 { 0.5 } else { -0.5 }];
        for r in 0..4 {
            assert_eq!(env.room_of(&centre(r)), Some(r));
        }
        let (target, other) = (centre(rooms[0]), centre((rooms[0] + 1) % 4));
        assert!(env.reaches(0, &other, &target), "entering the current room from another");
        assert!(!env.reaches(0, &target, &target), "staying inside is not entering");
        assert!(!env.reaches(0, &target, &other));
        // Starting inside the first room and staying pays nothing.
        let mut state = vec![0.0; 2 + CHECKPOINTS];
        env.reset(&mut Rng::new(2), &mut state);
        state[..2].copy_from_slice(&target);
        env.reset_to(&state).unwrap();
        assert_eq!(env.step(&[0.0, 0.0], &[], &mut state).unwrap().reward, 0.0);
        let walls = EnvConfig { task: Some(Task::RoomSequence), ..Default::default() };
        assert!(make_env("nav2d-wall", &walls).err().unwrap().to_string().contains("four-rooms"));
    }

    #[test]
    fn the_one_hot_must_be_one_hot() {
        let mut env = task("nav2d-wall", Task::Waypoints);
        let mut state = vec![0.0; 2 + CHECKPOINTS];
        env.reset(&mut Rng::new(1), &mut state);
        state[5] = 1.0;
        assert!(env.reset_to(&state).unwrap_err().to_string().contains("one-hot"));
        state[2..].iter_mut().for_each(|h| *h = 0.0);
        env.reset_to(&state).unwrap();
        let mut next = state.clone();
        assert_eq!(env.step(&[0.0, 0.0], &[], &mut next).unwrap().reward, 0.0, "all reached: no more reward");
    }
}
