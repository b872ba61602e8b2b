//! Hierarchical control through a frozen GCP (the paper's §4.3 and §6.7): the high level of a
//! two-level policy is an environment whose action is a command and whose step is a meta-step.
//!
//! At each meta-step the high-level action picks a goal g for the frozen GCP,
//! - **latent**: a latent z, g = ψ(z) with ψ the decoder fitted beside φ (appendix A.5), z the
//!   point of the source latents' principal box the action in [−1, 1]ᵈ stands for
//!   ([`CommanderSpec::box_point`]);
//! - **cluster**: a cluster c of k-means on φ of the dataset states, g = ψ(φ(s_i)) for a member
//!   s_i drawn uniformly (appendix A.6);
//! - **state**: a full goal state of the source states' principal box, mapped alike (HIRO-style commanding
//!   in state space);
//!
//! then the GCP acts for `meta_step` steps toward g, its actions sampled from π(a | s, g) as the
//! paper's low level does (or its mean action, [`LowLevel::Mean`]), and the task rewards of
//! those steps are summed into the one high-level reward. The task underneath is a
//! [`super::sequence::Sequence`]; its state (base state + one-hot of the checkpoint) is the
//! high-level state, and the GCP reads the base part. Everything the high level commands through
//! is frozen and read from a commander directory ([`Commander::load`]) that `arcrl up --phi-from`
//! writes into the run, so actors and the learner's evaluator build the same environment.

use super::sequence::{Sequence, CHECKPOINTS};
use super::{Env, EnvError, EnvSpec};
use crate::nn::checkpoint::load_policy;
use crate::nn::{Mlp, MlpWork, Policy};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

/// How the high level turns its action into the GCP's goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scheme {
    /// No high level: the policy acts on the task directly (the paper's flat-TRPO baseline).
    #[default]
    Flat,
    /// A latent z, decoded by ψ.
    Latent,
    /// One of k clusters of the representation's latents; a member's decoded latent.
    Cluster,
    /// A full goal state (ψ = identity).
    State,
}

impl Scheme {
    /// The config name.
    pub fn name(self) -> &'static str {
        match self {
            Scheme::Flat => "flat",
            Scheme::Latent => "latent",
            Scheme::Cluster => "cluster",
            Scheme::State => "state",
        }
    }
}

/// How the frozen GCP acts at the low level (`hrl.low_level`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LowLevel {
    /// a ~ π(a | s, g): the paper's "executes for 50 timesteps according to π(a | s, g_h)".
    #[default]
    Sampled,
    /// The GCP's mean action (deterministic; a GCP that reaches goals only with its noise does
    /// worse).
    Mean,
}

/// How the latent and state schemes read the high-level action (`hrl.action_scale`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionScale {
    /// In [−1, 1]ᵈ, mapped affinely onto the box of the points in their principal axes
    /// ([`PrincipalFrame`]): as [`ActionScale::Unit`], but a representation whose latents fill
    /// only a plane of their space (ARC's 5-D latent of the Ant spans 2 dimensions) is commanded
    /// on that plane, not at box corners that no state maps to and ψ decodes metres away.
    #[default]
    Principal,
    /// In [−1, 1]ᵈ, mapped affinely onto the axis-aligned box (rllab's normalised environments;
    /// the paper's TRPO ran on rllab): a Gaussian policy's unit noise spans the box whatever the
    /// latents' scale.
    Unit,
    /// The latent or state itself, clipped to the box: unit noise covers ±1 of it, a sliver of
    /// latents that span ±100.
    Raw,
}

/// The commander file's description (`commander.json`); the networks sit beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommanderSpec {
    /// How actions become goals.
    pub scheme: Scheme,
    /// Low-level steps per high-level step (the paper: 50).
    pub meta_step: usize,
    /// Whether the GCP's actions are sampled or its mean.
    #[serde(default)]
    pub low_level: LowLevel,
    /// How the high-level action maps onto the box below.
    #[serde(default)]
    pub action_scale: ActionScale,
    /// With [`ActionScale::Principal`]: the frame the box below is in.
    #[serde(default)]
    pub frame: Option<PrincipalFrame>,
    /// Lower bounds of the box of latents or states the high level commands in (`[0]` for
    /// clusters), in [`CommanderSpec::frame`]'s coordinates if it has one; [`ActionScale`] says
    /// how the action reaches it.
    pub low: Vec<f32>,
    /// Upper bounds (`[k − 1]` for clusters, whose action is the index itself).
    pub high: Vec<f32>,
    /// For clusters: each cluster's goals, the decoded latents of its members, flat (`n_c × state_dim`).
    #[serde(default)]
    pub clusters: Vec<Vec<f32>>,
    /// Which representation the goals come from (for the record).
    pub representation: String,
}

impl CommanderSpec {
    /// The point of the box `[low, high]` that the action stands for: with [`ActionScale::Unit`]
    /// and [`ActionScale::Principal`] the action `u ∈ [−1, 1]ᵈ` maps affinely onto it (the
    /// latter's box in its frame), with [`ActionScale::Raw`] it is the point.
    pub fn box_point(&self, u: &[f32]) -> Vec<f32> {
        let p: Vec<f32> = u
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(u, (l, h))| match self.action_scale {
                ActionScale::Unit | ActionScale::Principal => l + 0.5 * (u.clamp(-1.0, 1.0) + 1.0) * (h - l),
                ActionScale::Raw => u.clamp(*l, *h),
            })
            .collect();
        match &self.frame {
            Some(frame) => frame.point(&p),
            None => p,
        }
    }
}

/// The principal axes of a set of points: a point of the box in these coordinates, p, is the
/// latent or state `origin + Σⱼ pⱼ axesⱼ`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrincipalFrame {
    /// The points' mean.
    pub origin: Vec<f32>,
    /// Unit eigenvectors of the points' covariance, largest eigenvalue first, flat (`d × d`,
    /// row j the j-th axis).
    pub axes: Vec<f32>,
}

impl PrincipalFrame {
    /// The frame of `points` (row-major, `dim` wide), and the box of their coordinates in it.
    pub fn of(points: &[f32], dim: usize) -> (Self, Vec<f32>, Vec<f32>) {
        let n = (points.len() / dim).max(1);
        let mut mean = vec![0.0f64; dim];
        for row in points.chunks(dim) {
            mean.iter_mut().zip(row).for_each(|(m, &x)| *m += x as f64 / n as f64);
        }
        let mut cov = nalgebra::DMatrix::<f64>::zeros(dim, dim);
        for row in points.chunks(dim) {
            let c = nalgebra::DVector::from_iterator(dim, row.iter().zip(&mean).map(|(&x, m)| x as f64 - m));
            cov += &c * c.transpose() / n as f64;
        }
        let eig = nalgebra::SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..dim).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let axes: Vec<f32> = order
            .iter()
            .flat_map(|&j| eig.eigenvectors.column(j).iter().map(|&v| v as f32).collect::<Vec<_>>())
            .collect();
        let frame = Self { origin: mean.iter().map(|&m| m as f32).collect(), axes };
        let (mut low, mut high) = (vec![f32::INFINITY; dim], vec![f32::NEG_INFINITY; dim]);
        for row in points.chunks(dim) {
            for (j, axis) in frame.axes.chunks(dim).enumerate() {
                let p: f32 = row.iter().zip(&frame.origin).zip(axis).map(|((x, o), a)| (x - o) * a).sum();
                (low[j], high[j]) = (low[j].min(p), high[j].max(p));
            }
        }
        (frame, low, high)
    }

    /// The latent or state at coordinates `p`.
    pub fn point(&self, p: &[f32]) -> Vec<f32> {
        let dim = self.origin.len();
        let mut z = self.origin.clone();
        for (pj, axis) in p.iter().zip(self.axes.chunks(dim)) {
            z.iter_mut().zip(axis).for_each(|(z, a)| *z += pj * a);
        }
        z
    }
}

/// The frozen low level and goal map of a hierarchical run.
pub struct Commander {
    /// What `commander.json` says.
    pub spec: CommanderSpec,
    /// The frozen GCP.
    pub gcp: Policy,
    /// Its parameters.
    pub gcp_params: Vec<f32>,
    /// ψ for the latent scheme.
    pub psi: Option<(Mlp, Vec<f32>)>,
}

/// The file names inside a commander directory.
pub const COMMANDER_JSON: &str = "commander.json";
/// The frozen GCP's file.
pub const COMMANDER_GCP: &str = "gcp.safetensors";
/// ψ's file (latent scheme).
pub const COMMANDER_PSI: &str = "psi.safetensors";

fn config_error(reason: String) -> EnvError {
    EnvError::Config { env: "commanded", key: "commander", reason }
}

impl Commander {
    /// Reads and checks a commander directory.
    pub fn load(dir: &Path) -> Result<Self, EnvError> {
        let json = dir.join(COMMANDER_JSON);
        let text =
            std::fs::read_to_string(&json).map_err(|e| config_error(format!("{}: {e}", json.display())))?;
        let spec: CommanderSpec =
            serde_json::from_str(&text).map_err(|e| config_error(format!("{}: {e}", json.display())))?;
        let (gcp, gcp_params, _) =
            load_policy(&dir.join(COMMANDER_GCP)).map_err(|e| config_error(e.to_string()))?;
        let psi = match spec.scheme {
            Scheme::Latent => {
                let (net, params, _) = crate::phi_files::load_psi(&dir.join(COMMANDER_PSI))
                    .map_err(|e| config_error(e.to_string()))?;
                Some((net, params))
            }
            _ => None,
        };
        let commander = Self { spec, gcp, gcp_params, psi };
        commander.check()?;
        Ok(commander)
    }

    /// Every dimension agrees and every number is finite.
    pub fn check(&self) -> Result<(), EnvError> {
        let s = &self.spec;
        if s.scheme == Scheme::Flat {
            return Err(config_error("a commander needs a scheme other than `flat`".into()));
        }
        if s.meta_step == 0 {
            return Err(config_error("meta_step must be at least 1".into()));
        }
        if s.low.len() != s.high.len()
            || s.low.iter().zip(&s.high).any(|(l, h)| !(l.is_finite() && h.is_finite() && l <= h))
        {
            return Err(config_error(
                "the action box must be finite with low ≤ high in every dimension".into(),
            ));
        }
        let commands_points = matches!(s.scheme, Scheme::Latent | Scheme::State);
        match (&s.frame, s.action_scale == ActionScale::Principal && commands_points) {
            (None, true) => return Err(config_error("a principal action scale needs its frame".into())),
            (Some(f), true)
                if f.origin.len() != s.low.len()
                    || f.axes.len() != s.low.len() * s.low.len()
                    || !f.origin.iter().chain(&f.axes).all(|x| x.is_finite()) =>
            {
                return Err(config_error(format!(
                    "the principal frame must be finite, with an origin of {} and {} axes of as many",
                    s.low.len(),
                    s.low.len()
                )));
            }
            (Some(_), false) => {
                return Err(config_error("a frame is only for the principal action scale".into()))
            }
            _ => {}
        }
        let goal_dim = self.gcp.input_dim() / 2;
        match s.scheme {
            Scheme::Latent => {
                let (net, _) = self.psi.as_ref().expect("loaded with the latent scheme");
                if net.input_dim() != s.low.len() || net.output_dim() != goal_dim {
                    return Err(config_error(format!(
                        "ψ maps {} → {}, the action box has {} dimensions and the GCP's goals {}",
                        net.input_dim(),
                        net.output_dim(),
                        s.low.len(),
                        goal_dim
                    )));
                }
            }
            Scheme::Cluster => {
                if s.clusters.is_empty() || s.low.len() != 1 {
                    return Err(config_error("a cluster commander needs clusters and a 1-D action".into()));
                }
                if let Some(c) =
                    s.clusters.iter().position(|c| c.is_empty() || !c.len().is_multiple_of(goal_dim))
                {
                    return Err(config_error(format!(
                        "cluster {c} has no whole goal of dimension {goal_dim}"
                    )));
                }
            }
            Scheme::Flat => {}
            Scheme::State => {
                if s.low.len() != goal_dim {
                    return Err(config_error(format!(
                        "a state commander's action box has {} dimensions, the GCP's goals {goal_dim}",
                        s.low.len()
                    )));
                }
            }
        }
        Ok(())
    }

    /// The commander at `dir`, loaded once per process (every environment of an actor shares it).
    pub fn shared(dir: &Path) -> Result<Arc<Self>, EnvError> {
        static CACHE: OnceLock<Mutex<HashMap<PathBuf, Arc<Commander>>>> = OnceLock::new();
        let mut cache = CACHE.get_or_init(Default::default).lock().expect("commander cache");
        if let Some(c) = cache.get(dir) {
            return Ok(c.clone());
        }
        let c = Arc::new(Self::load(dir)?);
        cache.insert(dir.to_path_buf(), c.clone());
        Ok(c)
    }

    /// Writes the goal for `action` into `goal`, drawing a cluster member with `rng`.
    pub fn goal(&self, action: &[f32], rng: &mut Rng, work: &mut MlpWork, goal: &mut [f32]) {
        match self.spec.scheme {
            Scheme::Latent => {
                let (net, params) = self.psi.as_ref().expect("checked at load");
                net.forward(params, &self.spec.box_point(action), 1, work, goal);
            }
            Scheme::Cluster => {
                let k = self.spec.clusters.len();
                let c = (action[0].round().max(0.0) as usize).min(k - 1);
                let members = &self.spec.clusters[c];
                let n = members.len() / goal.len();
                let i = rng.below(n);
                goal.copy_from_slice(&members[i * goal.len()..(i + 1) * goal.len()]);
            }
            Scheme::State => goal.copy_from_slice(&self.spec.box_point(action)),
            Scheme::Flat => unreachable!("refused at load"),
        }
    }
}

/// The high-level environment: a [`Sequence`] task driven through a frozen GCP.
pub struct Commanded {
    task: Sequence,
    commander: Arc<Commander>,
    spec: EnvSpec,
    rng: Rng,
    work: MlpWork,
    gcp_input: Vec<f32>,
    gcp_mean: Vec<f32>,
    gcp_action: Vec<f32>,
    goal: Vec<f32>,
    low_state: Vec<f32>,
    trace: Vec<f32>,
}

impl Commanded {
    /// `task` commanded through `commander`; its horizon must be a whole number of meta-steps.
    pub fn new(task: Sequence, commander: Arc<Commander>) -> Result<Self, EnvError> {
        let t = task.spec().clone();
        let bd = task.base_state_dim();
        let m = commander.spec.meta_step;
        if commander.gcp.input_dim() != 2 * bd {
            return Err(config_error(format!(
                "the GCP takes {} inputs, this task's base state + goal is {}",
                commander.gcp.input_dim(),
                2 * bd
            )));
        }
        if !t.horizon.is_multiple_of(m) {
            return Err(EnvError::Config {
                env: t.name,
                key: "horizon",
                reason: format!("{} steps is not a whole number of meta-steps of {m}", t.horizon),
            });
        }
        let s = &commander.spec;
        let (action_dim, choices, action_low, action_high) = match s.scheme {
            Scheme::Cluster => (1, Some(s.clusters.len()), s.low.clone(), s.high.clone()),
            _ => match s.action_scale {
                ActionScale::Unit | ActionScale::Principal => {
                    (s.low.len(), None, vec![-1.0; s.low.len()], vec![1.0; s.low.len()])
                }
                ActionScale::Raw => (s.low.len(), None, s.low.clone(), s.high.clone()),
            },
        };
        let spec = EnvSpec { action_dim, action_low, action_high, horizon: t.horizon / m, choices, ..t };
        let ad = task.spec().action_dim;
        Ok(Self {
            task,
            commander,
            spec,
            rng: Rng::new(0),
            work: MlpWork::default(),
            gcp_input: vec![0.0; 2 * bd],
            gcp_mean: vec![0.0; ad],
            gcp_action: vec![0.0; ad],
            goal: vec![0.0; bd],
            low_state: vec![0.0; bd + CHECKPOINTS],
            trace: vec![],
        })
    }

    /// The goal the GCP was commanded with at the last meta-step.
    pub fn last_goal(&self) -> &[f32] {
        &self.goal
    }

    /// The task states after each low-level step of the last meta-step (`meta_step` rows): what
    /// `arcrl render` draws the path from.
    pub fn last_trace(&self) -> &[f32] {
        &self.trace
    }
}

impl Env for Commanded {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The task's start; the cluster-member stream is reseeded from `rng`, so episodes replay.
    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        self.task.reset(rng, state);
        self.rng = Rng::new(rng.next_u64());
    }

    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        self.task.reset_to(state)
    }

    fn state(&self, out: &mut [f32]) {
        self.task.state(out)
    }

    /// One meta-step: the command's goal, then `meta_step` steps of the GCP (sampled from the
    /// episode's stream, or its mean).
    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        let c = self.commander.clone();
        c.goal(action, &mut self.rng, &mut self.work, &mut self.goal);
        let bd = self.goal.len();
        self.task.state(&mut self.low_state);
        self.gcp_input[bd..].copy_from_slice(&self.goal);
        let mut reward = 0.0;
        self.trace.clear();
        for _ in 0..c.spec.meta_step {
            self.gcp_input[..bd].copy_from_slice(&self.low_state[..bd]);
            c.gcp.forward(&c.gcp_params, &self.gcp_input, 1, &mut self.work, &mut self.gcp_mean);
            match c.spec.low_level {
                LowLevel::Sampled => {
                    c.gcp.sample(&c.gcp_params, &self.gcp_mean, &mut self.rng, &mut self.gcp_action)
                }
                LowLevel::Mean => self.gcp_action.copy_from_slice(&self.gcp_mean),
            }
            // `step` checks and clips the GCP's action as for any policy.
            let out =
                self.task.step(&self.gcp_action, &[], &mut self.low_state).expect("a finite GCP action");
            reward += out.reward;
            self.trace.extend_from_slice(&self.low_state);
        }
        next_state.copy_from_slice(&self.low_state);
        reward
    }

    fn sample_goal(&mut self, _rng: &mut Rng, _goal: &mut [f32]) {}

    fn com_dims(&self) -> Option<[usize; 2]> {
        self.task.com_dims()
    }

    fn room_of(&self, state: &[f32]) -> Option<usize> {
        self.task.room_of(state)
    }

    fn limbs_at(&mut self, state: &[f32]) -> Option<Vec<[[f32; 2]; 2]>> {
        self.task.limbs_at(state)
    }

    fn goal_reward(&self, _state: &[f32], _goal: &[f32]) -> f32 {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::nav2d::{Layout, Nav2d};
    use crate::env::sequence::Checkpoints;
    use crate::env::EnvConfig;

    /// A linear GCP whose mean action is g − s (nav2d: move toward the goal, slowing near it).
    fn go_to_goal() -> (Policy, Vec<f32>) {
        let policy = Policy::gaussian(4, 2, &[]);
        // One layer: row-major 4 × 2 weights (input i, output j at i·2 + j), 2 biases, 2 log σ.
        let mut params = vec![0.0; policy.num_params()];
        params[0] = -1.0; // s_x → a_x
        params[3] = -1.0; // s_y → a_y
        params[4] = 1.0; // g_x → a_x
        params[7] = 1.0; // g_y → a_y
        (policy, params)
    }

    fn commander(scheme: Scheme, meta_step: usize, clusters: Vec<Vec<f32>>) -> Arc<Commander> {
        let (gcp, gcp_params) = go_to_goal();
        let (low, high) = match scheme {
            Scheme::Cluster => (vec![0.0], vec![(clusters.len() - 1) as f32]),
            _ => (vec![-1.0; 2], vec![1.0; 2]),
        };
        let psi = (scheme == Scheme::Latent).then(|| {
            let net = Mlp::new(&[2, 2], crate::nn::Activation::Relu);
            (net, crate::repr::identity_params(2))
        });
        let spec = CommanderSpec {
            scheme,
            meta_step,
            low_level: LowLevel::Mean,
            action_scale: ActionScale::Unit,
            frame: None,
            low,
            high,
            clusters,
            representation: "test".into(),
        };
        let c = Commander { spec, gcp, gcp_params, psi };
        c.check().unwrap();
        Arc::new(c)
    }

    fn waypoints() -> Sequence {
        let cfg = EnvConfig { horizon: Some(500), ..Default::default() };
        Sequence::waypoints(crate::env::make_env("nav2d-wall", &cfg).unwrap(), None).unwrap()
    }

    #[test]
    fn the_sampled_low_level_draws_from_the_gcps_gaussian_and_the_mean_one_does_not() {
        let sigma = 0.2f32;
        let high_with = |low_level: LowLevel| {
            let mut c = Arc::try_unwrap(commander(Scheme::State, 1, vec![])).ok().unwrap();
            let n = c.gcp_params.len();
            c.gcp_params[n - 2..].fill(sigma.ln());
            c.spec.low_level = low_level;
            Commanded::new(waypoints(), Arc::new(c)).unwrap()
        };
        // A start with free space all around (the wall is at the region's middle).
        let start = [-0.6f32, -0.6];
        let nav = Nav2d::new(Layout::Wall, &EnvConfig::default()).unwrap();
        assert!((-4..=4)
            .all(|i| (-4..=4).all(|j| nav.is_free(start[0] + 0.05 * i as f32, start[1] + 0.05 * j as f32))));
        // Displacements of one GCP step commanded at goal g from `start`, `n` times.
        let moves = |high: &mut Commanded, g: [f32; 2], n: usize| -> Vec<[f32; 2]> {
            let mut state = vec![0.0; 2 + CHECKPOINTS];
            high.reset(&mut Rng::new(7), &mut state);
            state[..2].copy_from_slice(&start);
            (0..n)
                .map(|_| {
                    high.reset_to(&state).unwrap();
                    let mut next = state.clone();
                    high.advance(&g, &mut next);
                    [next[0] - start[0], next[1] - start[1]]
                })
                .collect()
        };
        // The mean low level: a deterministic step of the GCP's mean, g − s, and its scale.
        let mut mean = high_with(LowLevel::Mean);
        let unit = moves(&mut mean, [start[0] + 0.1, start[1]], 2);
        assert_eq!(unit[0], unit[1], "the mean action is deterministic");
        let per_action = unit[0][0] / 0.1;
        assert!(per_action > 0.0 && unit[0][1].abs() < 1e-6, "{unit:?}");
        // Sampled at g = s: mean 0, standard deviation σ in each dimension, independent.
        let n = 4000;
        let draws = moves(&mut high_with(LowLevel::Sampled), start, n);
        for d in 0..2 {
            let a: Vec<f64> = draws.iter().map(|m| (m[d] / per_action) as f64).collect();
            let mu = a.iter().sum::<f64>() / n as f64;
            let sd = (a.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
            assert!(mu.abs() < 4.0 * sigma as f64 / (n as f64).sqrt(), "dimension {d}: mean {mu}");
            assert!((sd / sigma as f64 - 1.0).abs() < 0.06, "dimension {d}: sd {sd} against σ {sigma}");
        }
        let xy: f64 = draws.iter().map(|m| (m[0] * m[1]) as f64).sum::<f64>() / n as f64;
        assert!(xy.abs() / f64::from((per_action * sigma).powi(2)) < 0.1, "correlated draws: {xy}");
    }

    #[test]
    fn a_meta_step_is_meta_step_gcp_steps_with_their_rewards_summed() {
        let mut high = Commanded::new(waypoints(), commander(Scheme::State, 50, vec![])).unwrap();
        assert_eq!(high.spec().horizon, 500 / 50);
        assert_eq!((high.spec().action_dim, high.spec().state_dim), (2, 2 + CHECKPOINTS));
        let mut low = waypoints();
        let Checkpoints::Waypoints { points, .. } = low.checkpoints().clone() else { panic!() };
        // A start 0.3 m from the first waypoint with free space between (same side of the wall).
        let nav = Nav2d::new(Layout::Wall, &EnvConfig::default()).unwrap();
        let w = points[0];
        let start = [[w[0] + 0.3, w[1]], [w[0] - 0.3, w[1]], [w[0], w[1] + 0.3], [w[0], w[1] - 0.3]]
            .into_iter()
            .find(|p| {
                (0..=10).all(|i| {
                    nav.is_free(
                        w[0] + (p[0] - w[0]) * i as f32 / 10.0,
                        w[1] + (p[1] - w[1]) * i as f32 / 10.0,
                    )
                })
            })
            .expect("a free start next to the first waypoint");
        let mut state = vec![0.0; 2 + CHECKPOINTS];
        high.reset(&mut Rng::new(0), &mut state);
        state[..2].copy_from_slice(&start);
        high.reset_to(&state).unwrap();
        low.reset_to(&state).unwrap();
        // The same 50 steps by hand: the GCP's mean toward g, the task's rewards summed.
        let (gcp, params) = go_to_goal();
        let (mut s, mut total, mut a) = (state.clone(), 0.0, vec![0.0; 2]);
        let mut work = MlpWork::default();
        for _ in 0..50 {
            let input = [s[0], s[1], w[0], w[1]];
            gcp.forward(&params, &input, 1, &mut work, &mut a);
            total += low.step(&a, &[], &mut s).unwrap().reward;
        }
        let mut next = vec![0.0; 2 + CHECKPOINTS];
        let out = high.step(&w, &[], &mut next).unwrap();
        assert_eq!(out.reward, total);
        assert_eq!(next, s);
        assert_eq!(out.reward, 1.0, "the first waypoint was reached once");
        assert_eq!((next[2], next[3]), (0.0, 1.0), "and the checkpoint advanced");
        assert!(high.last_goal() == w);
    }

    #[test]
    fn cluster_goals_are_members_drawn_uniformly_and_latents_go_through_psi() {
        let clusters = vec![vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6], vec![-0.5, -0.5]];
        let c = commander(Scheme::Cluster, 5, clusters);
        let (mut rng, mut work, mut g) = (Rng::new(1), MlpWork::default(), [0.0; 2]);
        let mut seen = [0usize; 3];
        for _ in 0..300 {
            c.goal(&[0.0], &mut rng, &mut work, &mut g);
            let i = [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]
                .iter()
                .position(|m| *m == g)
                .expect("a member of cluster 0");
            seen[i] += 1;
        }
        assert!(seen.iter().all(|&k| k > 70), "uniform over members: {seen:?}");
        c.goal(&[1.0], &mut rng, &mut work, &mut g);
        assert_eq!(g, [-0.5, -0.5]);
        let high = Commanded::new(waypoints(), c).unwrap();
        assert_eq!(high.spec().choices, Some(2));
        assert_eq!((high.spec().action_dim, high.spec().horizon), (1, 100));
        let latent = commander(Scheme::Latent, 50, vec![]);
        latent.goal(&[0.25, 0.75], &mut rng, &mut work, &mut g);
        assert_eq!(g, [0.25, 0.75], "ψ = identity decodes z to itself");
    }

    #[test]
    fn the_high_level_acts_in_a_unit_box_mapped_onto_the_latents_box() {
        let mut c = Arc::try_unwrap(commander(Scheme::Latent, 50, vec![])).ok().unwrap();
        // Latents as ARC's on the paper's D_act target: a box of ±100 and one off-centre.
        (c.spec.low, c.spec.high) = (vec![-100.0, 10.0], vec![100.0, 30.0]);
        let c = Arc::new(c);
        let (mut rng, mut work, mut g) = (Rng::new(1), MlpWork::default(), [0.0; 2]);
        for (u, z) in [([-1.0, -1.0], [-100.0, 10.0]), ([0.0, 0.0], [0.0, 20.0]), ([1.0, 0.5], [100.0, 25.0])]
        {
            c.goal(&u, &mut rng, &mut work, &mut g);
            assert_eq!(g, z, "ψ = identity: the goal is the box point of {u:?}");
        }
        c.goal(&[3.0, -7.0], &mut rng, &mut work, &mut g);
        assert_eq!(g, [100.0, 10.0], "beyond the unit box: its edge");
        let mut raw = Arc::try_unwrap(commander(Scheme::Latent, 50, vec![])).ok().unwrap();
        raw.spec = CommanderSpec { action_scale: ActionScale::Raw, ..c.spec.clone() };
        raw.goal(&[0.5, 15.0], &mut rng, &mut work, &mut g);
        assert_eq!(g, [0.5, 15.0], "raw: the action is the latent");
        raw.goal(&[-300.0, 0.0], &mut rng, &mut work, &mut g);
        assert_eq!(g, [-100.0, 10.0], "raw: clipped to the box");
        let raw_high = Commanded::new(waypoints(), Arc::new(raw)).unwrap();
        assert_eq!(raw_high.spec().action_low, vec![-100.0, 10.0]);
        let high = Commanded::new(waypoints(), c).unwrap();
        assert_eq!(
            (high.spec().action_low.clone(), high.spec().action_high.clone()),
            (vec![-1.0; 2], vec![1.0; 2])
        );
    }

    #[test]
    fn a_principal_box_commands_latents_on_the_plane_they_fill() {
        // Latents on a line of a 2-D space, as ARC's 5-D Ant latents fill a plane: z = t·(3, 4)/5 + (1, 1).
        let points: Vec<f32> =
            (0..=10).flat_map(|i| [1.0 + 0.6 * (i as f32 - 5.0), 1.0 + 0.8 * (i as f32 - 5.0)]).collect();
        let (frame, low, high) = PrincipalFrame::of(&points, 2);
        assert!(frame.origin.iter().all(|o| (o - 1.0).abs() < 1e-5), "{:?}", frame.origin);
        assert!((frame.axes[0].abs() - 0.6).abs() < 1e-5 && (frame.axes[1].abs() - 0.8).abs() < 1e-5);
        assert!(
            (high[0] - low[0] - 10.0).abs() < 1e-4 && (high[1] - low[1]).abs() < 1e-4,
            "{low:?} {high:?}"
        );
        let mut c = Arc::try_unwrap(commander(Scheme::Latent, 50, vec![])).ok().unwrap();
        c.spec =
            CommanderSpec { action_scale: ActionScale::Principal, frame: Some(frame), low, high, ..c.spec };
        c.check().unwrap();
        let (mut rng, mut work, mut g) = (Rng::new(1), MlpWork::default(), [0.0; 2]);
        for u in [[-1.0, 0.3], [0.0, -1.0], [1.0, 1.0], [0.4, 0.0]] {
            c.goal(&u, &mut rng, &mut work, &mut g);
            let t = (g[0] - 1.0) / 0.6;
            assert!((1.0 + 0.8 * t - g[1]).abs() < 1e-4, "{u:?} → {g:?} is off the line");
            assert!(
                (t.abs() - 5.0 * u[0].abs()).abs() < 1e-3,
                "{u:?} → {g:?}: the first action spans the line"
            );
        }
        // The axis-aligned box of the same points commands its corners, off the line.
        let (l, h) = ([-2.0, -3.0], [4.0, 5.0]);
        c.spec = CommanderSpec {
            action_scale: ActionScale::Unit,
            frame: None,
            low: l.into(),
            high: h.into(),
            ..c.spec
        };
        c.goal(&[1.0, -1.0], &mut rng, &mut work, &mut g);
        assert_eq!(g, [4.0, -3.0]);
        let no_frame = CommanderSpec { action_scale: ActionScale::Principal, ..c.spec.clone() };
        c.spec = no_frame;
        assert!(c.check().unwrap_err().to_string().contains("needs its frame"));
    }

    #[test]
    fn bad_commanders_are_refused_with_the_reason() {
        let err = |c: Commander| c.check().unwrap_err().to_string();
        let (gcp, gcp_params) = go_to_goal();
        let spec = CommanderSpec {
            scheme: Scheme::State,
            meta_step: 50,
            low_level: LowLevel::Mean,
            action_scale: ActionScale::Unit,
            frame: None,
            low: vec![-1.0; 3],
            high: vec![1.0; 3],
            clusters: vec![],
            representation: "x".into(),
        };
        let e = err(Commander {
            spec: spec.clone(),
            gcp: gcp.clone(),
            gcp_params: gcp_params.clone(),
            psi: None,
        });
        assert!(e.contains("3 dimensions"), "{e}");
        let nan = CommanderSpec { low: vec![f32::NAN; 2], high: vec![1.0; 2], ..spec.clone() };
        let e = err(Commander { spec: nan, gcp: gcp.clone(), gcp_params: gcp_params.clone(), psi: None });
        assert!(e.contains("finite"), "{e}");
        let odd = Commanded::new(
            waypoints(),
            Arc::new(Commander {
                spec: CommanderSpec { meta_step: 30, low: vec![-1.0; 2], high: vec![1.0; 2], ..spec },
                gcp,
                gcp_params,
                psi: None,
            }),
        );
        assert!(odd.err().unwrap().to_string().contains("meta-steps"));
        let missing =
            Commander::load(std::path::Path::new("/nonexistent/commander")).err().unwrap().to_string();
        assert!(missing.contains("commander.json"), "{missing}");
    }
}
