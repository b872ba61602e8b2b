//! Environments and the one [`Env`] trait that every environment and downstream task implements.
//!
//! Goal space = state space (the paper's setting): a goal is a full state, the sparse goal reward
//! is `r(s, g) = ε − ‖s − g‖∞` when `‖s − g‖∞ < ε` and 0 otherwise, and success is `‖s − g‖∞ < ε`.
//! Episodes always run the whole horizon (no termination on success), so batches stay in lockstep.

pub mod ant;
pub mod batch;
pub mod commanded;
pub mod nav2d;
pub mod pendulum;
pub mod physics;
pub mod pusher;
pub mod reach_avoid;
pub mod sequence;
pub mod wheeled;

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

pub use batch::EnvBatch;

/// Largest action dimension of any environment; lets `step` clip into a stack buffer.
pub const MAX_ACTION_DIM: usize = 16;

/// A rejected environment input or configuration, naming the problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    /// The action slice has the wrong length.
    #[error("{env}: action has {got} values, expected {expected}")]
    ActionLength { env: &'static str, got: usize, expected: usize },
    /// The action holds NaN or ±Inf.
    #[error("{env}: action[{index}] = {value} is not finite")]
    NonFiniteAction { env: &'static str, index: usize, value: f32 },
    /// A state or goal slice has the wrong length.
    #[error("{env}: {what} has {got} values, expected {expected}")]
    Length { env: &'static str, what: &'static str, got: usize, expected: usize },
    /// A state holds NaN or ±Inf.
    #[error("{env}: state[{index}] = {value} is not finite")]
    NonFiniteState { env: &'static str, index: usize, value: f32 },
    /// A state that the environment cannot represent (outside the region, inside a wall, ...).
    #[error("{env}: invalid state: {reason}")]
    InvalidState { env: &'static str, reason: String },
    /// A configuration value that is impossible for this environment.
    #[error("{env}: config `{key}`: {reason}")]
    Config { env: &'static str, key: &'static str, reason: String },
    /// No environment has this name.
    #[error("unknown environment `{0}` (known: {known})", known = ENV_NAMES.join(", "))]
    Unknown(String),
}

/// The fixed facts about an environment that learners and message layouts depend on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvSpec {
    /// Preset name, e.g. `nav2d-wall`.
    pub name: &'static str,
    /// Dimension of the (Markov) state, which is also the observation.
    pub state_dim: usize,
    /// Dimension of the action.
    pub action_dim: usize,
    /// Dimension of the goal: `state_dim` for goal-reaching tasks, 0 for tasks without goals.
    pub goal_dim: usize,
    /// Lower action bounds; actions are clipped to them before stepping.
    pub action_low: Vec<f32>,
    /// Upper action bounds.
    pub action_high: Vec<f32>,
    /// Steps per episode.
    pub horizon: usize,
    /// Success threshold ε on ‖s − g‖∞ (unused when `goal_dim == 0`).
    pub epsilon: f32,
    /// For a choice among `k` discrete options (a high-level policy picking one of k clusters):
    /// `Some(k)`, the action is one value, the option's index in `[0, k)`, and the policy is
    /// categorical. None = continuous actions (a Gaussian policy).
    pub choices: Option<usize>,
}

/// What one step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// Task reward: the goal reward (plus the environment's own reward, if it has one).
    pub reward: f32,
    /// Whether the new state satisfies the goal (always false without goals).
    pub success: bool,
}

/// The sparse goal reward of the paper's appendix: `ε − ‖s−g‖∞` inside the ε-box, else 0.
pub fn sparse_goal_reward(state: &[f32], goal: &[f32], epsilon: f32) -> f32 {
    let d = linf_distance(state, goal);
    if d < epsilon {
        epsilon - d
    } else {
        0.0
    }
}

/// ‖a − b‖∞.
pub fn linf_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
}

/// A seeded, deterministic environment (same seed and actions → bitwise the same trajectory).
pub trait Env: Send {
    /// Dimensions, bounds, horizon and ε.
    fn spec(&self) -> &EnvSpec;

    /// Writes a start state sampled from the environment's start distribution and resets to it.
    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]);

    /// Resets to exactly `state` (as returned by [`Env::state`]), or explains why it cannot.
    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError>;

    /// Writes the current state.
    fn state(&self, out: &mut [f32]);

    /// Advances one control step with an action already checked and clipped to the bounds;
    /// writes the new state and returns the environment's own reward (0 for pure goal tasks).
    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32;

    /// Writes a goal sampled from the goal distribution (a reachable state).
    fn sample_goal(&mut self, rng: &mut Rng, goal: &mut [f32]);

    /// For environments with walls: the shortest free path from `start` to `goal` divided by
    /// their straight-line distance (1 when nothing is in the way). Evaluation uses it to report
    /// success on pairs a wall blocks separately ([`nav2d::BLOCKED_DETOUR`]).
    fn detour_ratio(&self, _start: &[f32], _goal: &[f32]) -> Option<f32> {
        None
    }

    /// Which two state coordinates are the horizontal position (x, y) of the body's centre of
    /// mass, for environments that move through a plane: what the hand-specified shaping baseline
    /// and the final-distance metric of large-region goal reaching measure. None for the others.
    fn com_dims(&self) -> Option<[usize; 2]> {
        None
    }

    /// Writes a goal state with the centre of mass at rest at `xy` (facing `heading`, for bodies
    /// whose heading is part of the state): what a task with a fixed goal position commands a GCP
    /// with. False (and `goal` untouched) for environments that cannot.
    fn goal_at(&self, _xy: [f32; 2], _heading: f32, _goal: &mut [f32]) -> bool {
        false
    }

    /// For bodies with legs: every limb of the pose `state` projected on the floor, as (x, y) of
    /// its two ends (the environment is reset to `state`). None for point and rigid bodies.
    fn limbs_at(&mut self, _state: &[f32]) -> Option<Vec<[[f32; 2]; 2]>> {
        None
    }

    /// For four-rooms layouts: the room (quadrant, 0–3: +1 for x ≥ 0, +2 for y ≥ 0) `state` is
    /// in. None for the others.
    fn room_of(&self, _state: &[f32]) -> Option<usize> {
        None
    }

    /// For tasks with a region to stay out of: whether `state` is inside it. None for the others.
    fn forbidden(&self, _state: &[f32]) -> Option<bool> {
        None
    }

    /// The goal reward; the paper's sparse reward unless the environment overrides it.
    fn goal_reward(&self, state: &[f32], goal: &[f32]) -> f32 {
        sparse_goal_reward(state, goal, self.spec().epsilon)
    }

    /// Whether `state` reaches `goal`.
    fn success(&self, state: &[f32], goal: &[f32]) -> bool {
        linf_distance(state, goal) < self.spec().epsilon
    }

    /// Checks the action (length, finiteness), clips it to the bounds, advances, and scores the
    /// new state against `goal` (ignored when the task has no goal).
    fn step(&mut self, action: &[f32], goal: &[f32], next_state: &mut [f32]) -> Result<StepResult, EnvError> {
        let spec = self.spec();
        let n = spec.action_dim;
        if action.len() != n {
            return Err(EnvError::ActionLength { env: spec.name, got: action.len(), expected: n });
        }
        if goal.len() != spec.goal_dim {
            return Err(EnvError::Length {
                env: spec.name,
                what: "goal",
                got: goal.len(),
                expected: spec.goal_dim,
            });
        }
        let mut clipped = [0.0f32; MAX_ACTION_DIM];
        for (i, &a) in action.iter().enumerate() {
            if !a.is_finite() {
                return Err(EnvError::NonFiniteAction { env: spec.name, index: i, value: a });
            }
            clipped[i] = a.clamp(spec.action_low[i], spec.action_high[i]);
        }
        let has_goal = spec.goal_dim > 0;
        let own = self.advance(&clipped[..n], next_state);
        if !has_goal {
            return Ok(StepResult { reward: own, success: false });
        }
        Ok(StepResult {
            reward: own + self.goal_reward(next_state, goal),
            success: self.success(next_state, goal),
        })
    }
}

/// The room of the four-rooms layouts a position is in: the quadrant, +1 for x ≥ 0, +2 for y ≥ 0.
pub fn quadrant(x: f32, y: f32) -> usize {
    (x >= 0.0) as usize + 2 * (y >= 0.0) as usize
}

/// Checks a state slice's length and finiteness, the shared part of every `reset_to`.
pub fn check_state(spec: &EnvSpec, state: &[f32]) -> Result<(), EnvError> {
    if state.len() != spec.state_dim {
        return Err(EnvError::Length {
            env: spec.name,
            what: "state",
            got: state.len(),
            expected: spec.state_dim,
        });
    }
    if let Some((index, &value)) = state.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(EnvError::NonFiniteState { env: spec.name, index, value });
    }
    Ok(())
}

/// Every environment preset name.
pub const ENV_NAMES: &[&str] =
    &["nav2d-wall", "nav2d-rooms", "wheeled", "wheeled-rooms", "ant", "pusher", "pendulum"];

/// Environment settings a run config may change; anything unset keeps the preset's value.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Side length (m) of the square region navigation tasks live in.
    pub region: Option<f32>,
    /// Success threshold ε on ‖s − g‖∞.
    pub epsilon: Option<f32>,
    /// Steps per episode.
    pub horizon: Option<usize>,
    /// Pusher only: use the appendix's shaped reward `r_sparse − ‖h−o‖ − 2‖o−o_g‖`.
    pub shaped_reward: Option<bool>,
    /// nav2d only, a training curriculum: the fraction of training episodes whose goal is
    /// redrawn until a wall blocks the pair (detour ≥ 1.3×). Unset = uniform goals (the paper);
    /// evaluation always uses uniform goals.
    pub blocked_goal_fraction: Option<f32>,
    /// nav2d only: the detour ratio a curriculum goal must reach to count as blocked. Unset =
    /// 1.3 ([`nav2d::BLOCKED_DETOUR`], the evaluation's threshold); larger values train more on
    /// goals just behind a wall, where a GCP fails most.
    pub blocked_goal_detour: Option<f32>,
    /// nav2d only: metres moved per step at full action. Unset = 5 % of the region side (0.1 m in
    /// the 2 m square), so the whole task scales with the region; the shaping task sets 0.1 m in
    /// the 8 m square, so the small-region GCP meets the same dynamics over a larger space.
    pub step_length: Option<f32>,
    /// ant only: where episodes start. Unset = `region`, the paper's arbitrary starts (the torso
    /// uniform in the region square); `origin` = gym's fixed start at the origin.
    pub start: Option<Start>,
    /// ant only: rapier solver substeps per 10 ms physics step. Unset = 1
    /// ([`ant::SOLVER_SUBSTEPS`]); 2 steps the contacts more finely at twice the cost.
    pub solver_substeps: Option<usize>,
    /// ant only: whether the body's parts collide with each other. Unset = false, as in ant.xml
    /// (`conaffinity="0"`: only the floor touches the body); true also collides its parts.
    pub self_contacts: Option<bool>,
    /// A downstream task on top of the environment (wheeled, ant); unset = the environment's
    /// own goal reaching.
    pub task: Option<Task>,
    /// Hierarchical control of a `waypoints` or `room-sequence` task: the directory of the frozen
    /// GCP and goal map the high level commands through ([`commanded::Commander`]). Written by
    /// `arcrl up --phi-from` for runs with `hrl.scheme` set (`<run>/checkpoints/commander`); unset =
    /// the task is acted on directly (the flat baseline).
    pub commander: Option<String>,
}

/// Where the Ant's episodes start ([`EnvConfig::start`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Start {
    /// Torso centre uniform in the region square, the rest gym's start noise.
    Region,
    /// Gym's start at the origin.
    Origin,
}

/// Downstream tasks that wrap an environment, keeping its state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Reach a fixed goal while staying out of a disc on the straight path
    /// ([`reach_avoid`], the paper's §6.6).
    ReachAvoid,
    /// Visit 50 fixed waypoints in turn ([`sequence`], appendix A.5).
    Waypoints,
    /// Enter 50 fixed rooms in turn, never the same twice in a row ([`sequence`], appendix A.6).
    RoomSequence,
}

/// Builds the environment `name` with `config` applied.
pub fn make_env(name: &str, config: &EnvConfig) -> Result<Box<dyn Env>, EnvError> {
    let env: Box<dyn Env> = match name {
        "nav2d-wall" => Box::new(nav2d::Nav2d::new(nav2d::Layout::Wall, config)?),
        "nav2d-rooms" => Box::new(nav2d::Nav2d::new(nav2d::Layout::Rooms, config)?),
        "wheeled" => Box::new(wheeled::Wheeled::new(false, config)?),
        "wheeled-rooms" => Box::new(wheeled::Wheeled::new(true, config)?),
        "ant" => Box::new(ant::Ant::new(config)?),
        "pusher" => Box::new(pusher::Pusher::new(config)?),
        "pendulum" => Box::new(pendulum::Pendulum::new(config)?),
        other => return Err(EnvError::Unknown(other.to_string())),
    };
    if config.commander.is_some() && !matches!(config.task, Some(Task::Waypoints | Task::RoomSequence)) {
        return Err(EnvError::Config {
            env: env.spec().name,
            key: "commander",
            reason: "a commander drives a `waypoints` or `room-sequence` task; set `task`".into(),
        });
    }
    match config.task {
        None => Ok(env),
        Some(Task::ReachAvoid) => {
            let geometry = reach_avoid::Geometry::for_env(env.spec().name, config.region)?;
            Ok(Box::new(reach_avoid::ReachAvoid::new(env, geometry)?))
        }
        Some(task @ (Task::Waypoints | Task::RoomSequence)) => {
            let sequence = match task {
                Task::Waypoints => sequence::Sequence::waypoints(env, config.region)?,
                _ => sequence::Sequence::rooms(env)?,
            };
            match &config.commander {
                None => Ok(Box::new(sequence)),
                Some(dir) => {
                    let commander = commanded::Commander::shared(std::path::Path::new(dir))?;
                    Ok(Box::new(commanded::Commanded::new(sequence, commander)?))
                }
            }
        }
    }
}

/// The sequence task of `config` (`waypoints` or `room-sequence`) on environment `name`, as its
/// own type (what a commanded high level and `arcrl render` wrap); the commander is not applied.
pub fn make_sequence(name: &str, config: &EnvConfig) -> Result<sequence::Sequence, EnvError> {
    let base = make_env(name, &EnvConfig { task: None, commander: None, ..config.clone() })?;
    match config.task {
        Some(Task::Waypoints) => sequence::Sequence::waypoints(base, config.region),
        Some(Task::RoomSequence) => sequence::Sequence::rooms(base),
        _ => Err(EnvError::Config {
            env: base.spec().name,
            key: "task",
            reason: "not a sequence task (`waypoints`, `room-sequence`)".into(),
        }),
    }
}

/// Validates the settings common to every environment and applies them to `spec`.
pub(crate) fn apply_common(spec: &mut EnvSpec, config: &EnvConfig) -> Result<(), EnvError> {
    if let Some(eps) = config.epsilon {
        if !(eps.is_finite() && eps > 0.0) {
            return Err(EnvError::Config {
                env: spec.name,
                key: "epsilon",
                reason: format!("must be a finite number > 0, got {eps}"),
            });
        }
        spec.epsilon = eps;
    }
    if let Some(h) = config.horizon {
        if h == 0 {
            return Err(EnvError::Config {
                env: spec.name,
                key: "horizon",
                reason: "must be at least 1 step".into(),
            });
        }
        spec.horizon = h;
    }
    Ok(())
}

/// Reads the region side length, checking it is a positive finite number.
pub(crate) fn region_side(env: &'static str, config: &EnvConfig, default: f32) -> Result<f32, EnvError> {
    let side = config.region.unwrap_or(default);
    if !(side.is_finite() && side > 0.0) {
        return Err(EnvError::Config {
            env,
            key: "region",
            reason: format!("must be a finite side length > 0 m, got {side}"),
        });
    }
    Ok(side)
}
