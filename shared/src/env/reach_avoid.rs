//! Reach-while-avoid (the paper's §6.6 and appendix A.4), the downstream task whose policy sees
//! only φ(s): the body starts at (−1.5, −1.5), must reach (1.5, 1.5) and is penalised inside a
//! disc of radius 1 at the origin, `r = −d_goal − 4·1{d_origin < 1}`, horizon 200 (the Ant).
//!
//! The task wraps a base environment (`ant`, or `wheeled` with the geometry scaled to its region)
//! and keeps its state, so a φ fitted on the base environment's rollouts reads it unchanged.
//! Distances are measured in task units (metres divided by the scale), so the reward keeps the
//! paper's balance between progress and the disc's penalty at any scale.
//!
//! The goal is part of every episode as a fixed goal state (the body at rest at the goal
//! position), so the GCP commanded straight at the goal, the paper's −760 baseline, runs on the
//! task unchanged; policies that see only φ(s) or s drop it (`policy_input`).

use super::{Env, EnvError, EnvSpec};
use crate::rng::Rng;

/// Where the task's start, goal and disc are, in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Metres per task unit: 1 for the Ant (the paper's numbers), region / 5 m for the car.
    pub scale: f32,
    /// Start position of the centre of mass.
    pub start: [f32; 2],
    /// Goal position.
    pub goal: [f32; 2],
    /// Centre of the disc to avoid.
    pub disc_centre: [f32; 2],
    /// Its radius.
    pub disc_radius: f32,
    /// Reached when the centre of mass is this close to the goal.
    pub success_radius: f32,
}

/// The paper's numbers for the Ant, in its units.
const START: f32 = -1.5;
const GOAL: f32 = 1.5;
const DISC_RADIUS: f32 = 1.0;
const SUCCESS_RADIUS: f32 = 0.5;
/// Penalty per step inside the disc.
pub const DISC_PENALTY: f32 = 4.0;
/// The square (m) the paper's Ant geometry is read in; the car's geometry is scaled from it to the
/// car's region.
const ANT_GOAL_SQUARE: f32 = super::ant::WIDE_REGION_SIDE;

impl Geometry {
    /// The paper's geometry scaled by `scale` metres per unit.
    pub fn scaled(scale: f32) -> Self {
        Self {
            scale,
            start: [START * scale; 2],
            goal: [GOAL * scale; 2],
            disc_centre: [0.0; 2],
            disc_radius: DISC_RADIUS * scale,
            success_radius: SUCCESS_RADIUS * scale,
        }
    }

    /// The geometry for base environment `env` in a region of side `region` metres (None: the
    /// environment's default), or why the task does not exist there.
    pub fn for_env(env: &str, region: Option<f32>) -> Result<Self, EnvError> {
        match env {
            "ant" => Ok(Self::scaled(1.0)),
            "wheeled" => {
                let side = region.unwrap_or(super::wheeled::DEFAULT_REGION);
                Ok(Self::scaled(side / ANT_GOAL_SQUARE))
            }
            other => Err(EnvError::Config {
                env: "reach-avoid",
                key: "task",
                reason: format!(
                    "reach-avoid is defined for `ant` and `wheeled` (open floor, a centre of mass), not `{other}`"
                ),
            }),
        }
    }

    fn distance(a: [f32; 2], x: f32, y: f32) -> f32 {
        ((x - a[0]).powi(2) + (y - a[1]).powi(2)).sqrt()
    }

    /// The task reward at a centre-of-mass position.
    pub fn reward(&self, x: f32, y: f32) -> f32 {
        let d_goal = Self::distance(self.goal, x, y) / self.scale;
        let inside = self.in_disc(x, y);
        -d_goal - if inside { DISC_PENALTY } else { 0.0 }
    }

    /// Whether a centre-of-mass position is inside the disc.
    pub fn in_disc(&self, x: f32, y: f32) -> bool {
        Self::distance(self.disc_centre, x, y) < self.disc_radius
    }

    /// Whether a centre-of-mass position has reached the goal.
    pub fn reached(&self, x: f32, y: f32) -> bool {
        Self::distance(self.goal, x, y) < self.success_radius
    }
}

/// A base environment with the reach-while-avoid task on top.
pub struct ReachAvoid {
    base: Box<dyn Env>,
    spec: EnvSpec,
    geometry: Geometry,
    com: [usize; 2],
    goal_state: Vec<f32>,
}

impl ReachAvoid {
    /// The task on `base` (with the base's horizon), laid out by `geometry`.
    pub fn new(base: Box<dyn Env>, geometry: Geometry) -> Result<Self, EnvError> {
        let mut spec = base.spec().clone();
        let name = spec.name;
        let com = base.com_dims().ok_or_else(|| EnvError::Config {
            env: name,
            key: "task",
            reason: "reach-avoid needs an environment with a centre-of-mass position".into(),
        })?;
        spec.goal_dim = spec.state_dim;
        let mut goal_state = vec![0.0; spec.state_dim];
        let heading = (geometry.goal[1] - geometry.start[1]).atan2(geometry.goal[0] - geometry.start[0]);
        if !base.goal_at(geometry.goal, heading, &mut goal_state) {
            return Err(EnvError::Config {
                env: name,
                key: "task",
                reason: "this environment cannot place a goal state at a position".into(),
            });
        }
        Ok(Self { base, spec, geometry, com, goal_state })
    }

    /// The task's layout.
    pub fn geometry(&self) -> Geometry {
        self.geometry
    }

    fn position(&self, state: &[f32]) -> (f32, f32) {
        (state[self.com[0]], state[self.com[1]])
    }
}

impl Env for ReachAvoid {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The base's start distribution (joint noise, the car's heading) moved to the task's start.
    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        self.base.reset(rng, state);
        state[self.com[0]] = self.geometry.start[0];
        state[self.com[1]] = self.geometry.start[1];
        self.base.reset_to(state).expect("the task's start is a free position of the base");
        self.base.state(state);
    }

    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        self.base.reset_to(state)
    }

    fn state(&self, out: &mut [f32]) {
        self.base.state(out)
    }

    /// The base's own reward (0 for goal-reaching bases) plus the task's.
    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        let own = self.base.advance(action, next_state);
        let (x, y) = self.position(next_state);
        own + self.geometry.reward(x, y)
    }

    /// The fixed goal: the body at rest at the goal position.
    fn sample_goal(&mut self, _rng: &mut Rng, goal: &mut [f32]) {
        goal.copy_from_slice(&self.goal_state);
    }

    fn com_dims(&self) -> Option<[usize; 2]> {
        Some(self.com)
    }

    fn goal_at(&self, xy: [f32; 2], heading: f32, goal: &mut [f32]) -> bool {
        self.base.goal_at(xy, heading, goal)
    }

    fn limbs_at(&mut self, state: &[f32]) -> Option<Vec<[[f32; 2]; 2]>> {
        self.base.limbs_at(state)
    }

    /// No sparse goal reward: the task's reward is all in [`Env::advance`].
    fn goal_reward(&self, _state: &[f32], _goal: &[f32]) -> f32 {
        0.0
    }

    /// Within the success radius of the goal position, whatever the rest of the state.
    fn success(&self, state: &[f32], _goal: &[f32]) -> bool {
        let (x, y) = self.position(state);
        self.geometry.reached(x, y)
    }

    fn forbidden(&self, state: &[f32]) -> Option<bool> {
        let (x, y) = self.position(state);
        Some(self.geometry.in_disc(x, y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{make_env, EnvConfig, Task};

    fn task(env: &str) -> Box<dyn Env> {
        let cfg = EnvConfig { task: Some(Task::ReachAvoid), ..Default::default() };
        make_env(env, &cfg).unwrap()
    }

    #[test]
    fn the_ant_task_has_the_papers_numbers() {
        let g = Geometry::for_env("ant", None).unwrap();
        assert_eq!((g.start, g.goal, g.disc_radius, g.success_radius), ([-1.5; 2], [1.5; 2], 1.0, 0.5));
        // At the start: d_goal = 3√2, outside the disc.
        assert!((g.reward(-1.5, -1.5) + 18f32.sqrt()).abs() < 1e-5);
        // At the origin: d_goal = 1.5√2 and the penalty.
        assert!((g.reward(0.0, 0.0) + 4.5f32.sqrt() + DISC_PENALTY).abs() < 1e-5);
        assert!(g.in_disc(0.7, 0.7) && !g.in_disc(0.71, 0.71));
        assert!(g.reached(1.2, 1.2) && !g.reached(1.1, 1.1));
        assert_eq!(task("ant").spec().horizon, 200);
    }

    #[test]
    fn the_car_task_is_scaled_to_its_region_and_rewards_in_task_units() {
        let g = Geometry::for_env("wheeled", None).unwrap();
        assert!((g.scale - 0.6).abs() < 1e-6);
        assert!((g.start[0] + 0.9).abs() < 1e-6 && (g.disc_radius - 0.6).abs() < 1e-6);
        // The same point in task units scores the same as the Ant's.
        let ant = Geometry::for_env("ant", None).unwrap();
        assert!((g.reward(-0.9, -0.9) - ant.reward(-1.5, -1.5)).abs() < 1e-5);
        assert!(Geometry::for_env("wheeled", Some(6.0)).unwrap().scale > 1.19);
    }

    #[test]
    fn episodes_start_at_the_start_with_the_fixed_goal_and_score_the_disc() {
        let mut env = task("wheeled");
        let spec = env.spec().clone();
        assert_eq!(spec.goal_dim, spec.state_dim);
        let (mut s, mut g) = (vec![0.0; 6], vec![0.0; 6]);
        let mut rng = Rng::new(3);
        env.reset(&mut rng, &mut s);
        env.sample_goal(&mut rng, &mut g);
        assert!((s[0] + 0.9).abs() < 1e-3 && (s[1] + 0.9).abs() < 1e-3, "start {s:?}");
        assert!((g[0] - 0.9).abs() < 1e-6 && (g[1] - 0.9).abs() < 1e-6, "goal {g:?}");
        let mut next = vec![0.0; 6];
        let out = env.step(&[0.0, 0.0], &g, &mut next).unwrap();
        // At rest at the start: −d_goal only, no sparse reward, not reached, not in the disc.
        assert!((out.reward + 18f32.sqrt()).abs() < 0.01, "reward {}", out.reward);
        assert!(!out.success);
        assert_eq!(env.forbidden(&next), Some(false));
        env.reset_to(&[0.1, 0.0, 1.0, 0.0, 0.0, 0.0]).unwrap();
        let out = env.step(&[0.0, 0.0], &g, &mut next).unwrap();
        assert_eq!(env.forbidden(&next), Some(true));
        assert!(out.reward < -DISC_PENALTY);
        env.reset_to(&[0.8, 0.9, 1.0, 0.0, 0.0, 0.0]).unwrap();
        assert!(env.step(&[0.0, 0.0], &g, &mut next).unwrap().success);
    }

    #[test]
    fn the_task_is_refused_where_it_is_not_defined() {
        let cfg = EnvConfig { task: Some(Task::ReachAvoid), ..Default::default() };
        let err = make_env("nav2d-wall", &cfg).err().expect("refused").to_string();
        assert!(err.contains("task") && err.contains("reach-avoid"), "{err}");
    }
}
