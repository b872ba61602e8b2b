//! The episodes of a rendering: the evaluator's deterministic episodes of the run's policy (or,
//! for a hierarchical run, of its high level commanding the frozen GCP), and what each did.

use super::scene::View;
use anyhow::{bail, Context, Result};
use arcrl_learner::update::{eval_env_config, evaluation_envs};
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::{linf_distance, make_env, EnvSpec};
use arcrl_shared::nn::{Mlp, Policy};
use arcrl_shared::phi::load_phi;
use arcrl_shared::repr::{identity_params, phi_network, Method};
use arcrl_shared::rollout::{collect, CollectWork, InputMap, RolloutLayout, RolloutView};
use arcrl_shared::run_dir::RunDir;
use std::path::Path;

/// One rendered episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Positions (x, y) at steps 0..=T.
    pub path: Vec<(f64, f64)>,
    /// Headings (cos θ, sin θ) at steps 0..=T; empty for bodies without one drawn.
    pub heading: Vec<(f64, f64)>,
    /// The goal's position (None for tasks without goals).
    pub goal: Option<(f64, f64)>,
    /// The goal's heading (cos θ, sin θ), for bodies whose heading is drawn.
    pub goal_heading: Option<(f64, f64)>,
    /// Steps taken when the goal test first held (None if it never did).
    pub reached_after: Option<usize>,
    /// Whether the goal test holds at the final step (a policy may pass through the goal and leave).
    pub ends_at_goal: bool,
    /// Distance (m) from the final position to the goal's position.
    pub final_distance: Option<f64>,
    /// ‖s_T − g‖∞ over the whole state, what the success test compares with ε.
    pub final_linf: Option<f32>,
    /// For bodies with legs, in the first episode: the limbs (floor projections of both ends) at
    /// a few steps.
    pub bodies: Vec<(usize, Vec<[[f32; 2]; 2]>)>,
    /// A hierarchical run: the goals the high level commanded, each with the step it was given at.
    pub subgoals: Vec<(usize, (f64, f64))>,
    /// A task of checkpoints: how many the episode reached.
    pub checkpoints: Option<usize>,
}

/// A checkpoint of a sequence task drawn on the panel: a numbered waypoint circle, or a room's
/// checkpoint numbers at its centre.
#[derive(Debug, Clone, PartialEq)]
pub struct Landmark {
    /// Where (m).
    pub at: (f64, f64),
    /// The circle's radius, for waypoints.
    pub radius: Option<f64>,
    /// The checkpoint numbers (1-based, in order).
    pub label: String,
}

impl Episode {
    /// What happened, for the legend and the terminal.
    pub fn outcome(&self) -> String {
        if let Some(k) = self.checkpoints {
            return format!("{k} checkpoint{} reached", if k == 1 { "" } else { "s" });
        }
        match (self.reached_after, self.final_distance) {
            (Some(t), _) => {
                let steps = if t == 1 { "step" } else { "steps" };
                let left = if self.ends_at_goal { "" } else { ", then left" };
                format!("reached after {t} {steps}{left}")
            }
            (None, Some(d)) => format!("missed, ends {d:.2} m from the goal"),
            (None, None) => "no goal".to_string(),
        }
    }
}

/// The φ a run's policy sees states through: the run's frozen `checkpoints/phi.safetensors`
/// (the identity for the `state` representation).
pub(super) fn run_phi(run: &RunDir, cfg: &TrainConfig) -> Result<(Mlp, Vec<f32>)> {
    let sd = make_env(&cfg.env, &cfg.env_config)?.spec().state_dim;
    if cfg.repr.method == Method::State {
        return Ok((phi_network(sd, &cfg.repr), identity_params(sd)));
    }
    let path = run.phi();
    let (net, params, _) = load_phi(&path)
        .with_context(|| format!("reading the φ the policy sees states through, {}", path.display()))?;
    Ok((net, params))
}

/// `n` deterministic episodes of the run's task (the evaluator's environments and code path),
/// after checking that the policy fits the environment.
#[allow(clippy::too_many_arguments)]
pub(super) fn roll_out(
    cfg: &TrainConfig,
    policy: &Policy,
    params: &[f32],
    inputs: InputMap,
    policy_path: &Path,
    view: &View,
    n: usize,
    seed: u64,
) -> Result<(EnvSpec, Vec<Episode>)> {
    let (mut envs, mut rng) = evaluation_envs(cfg, seed, n)?;
    let spec = envs.spec().clone();
    let (sd, gd) = (spec.state_dim, spec.goal_dim);
    let want = inputs.width(sd, gd);
    if policy.input_dim() != want || policy.act_dim != spec.action_dim {
        let what = match inputs {
            InputMap::StateGoal => format!("state {sd} + goal {gd}"),
            InputMap::State => format!("state {sd}"),
            InputMap::Phi { .. } => format!("φ(s) of width {want}"),
        };
        bail!(
            "{}: the policy takes {} inputs and gives {} actions, but {} needs {want} inputs ({what}) and {} actions",
            policy_path.display(),
            policy.input_dim(),
            policy.act_dim,
            spec.name,
            spec.action_dim
        );
    }
    let layout = RolloutLayout::for_spec(&spec, n);
    let mut buf = vec![0.0; layout.len()];
    collect(&mut envs, policy, params, inputs, true, &mut rng, &mut CollectWork::default(), &mut buf)?;
    let v = RolloutView::new(layout, 0, &buf).map_err(anyhow::Error::msg)?;
    let t_max = layout.n_steps;
    let [px, py] = view.pos;
    // Legged bodies: their limbs at the start, at each quarter and at the end.
    let mut body_env = make_env(&cfg.env, &eval_env_config(cfg))?;
    let body_steps: Vec<usize> = (0..=BODY_FRAMES).map(|k| k * t_max / BODY_FRAMES).collect();
    let episodes = (0..n)
        .map(|i| {
            let state = |t: usize| &v.states_at(t)[i * sd..(i + 1) * sd];
            let path = (0..=t_max).map(|t| (state(t)[px] as f64, state(t)[py] as f64)).collect::<Vec<_>>();
            let heading = view.heading.map_or(vec![], |[c, s]| {
                (0..=t_max).map(|t| (state(t)[c] as f64, state(t)[s] as f64)).collect()
            });
            let goal_row = &v.goals()[i * gd..(i + 1) * gd];
            let goal = (gd > 0).then(|| (goal_row[px] as f64, goal_row[py] as f64));
            let goal_heading =
                view.heading.filter(|_| gd == sd).map(|[c, s]| (goal_row[c] as f64, goal_row[s] as f64));
            let reached_after = (0..t_max).find(|&t| v.success()[t * n + i] > 0.5).map(|t| t + 1);
            let ends_at_goal = t_max > 0 && v.success()[(t_max - 1) * n + i] > 0.5;
            let end = path[t_max];
            let final_distance = goal.map(|(gx, gy)| ((end.0 - gx).powi(2) + (end.1 - gy).powi(2)).sqrt());
            let final_linf = (gd == sd && gd > 0).then(|| linf_distance(state(t_max), goal_row));
            // The first episode's body only: four legs of 0.85 m at five steps already fill a panel.
            let bodies = match i {
                0 => body_steps.iter().filter_map(|&t| body_env.limbs_at(state(t)).map(|l| (t, l))).collect(),
                _ => vec![],
            };
            Episode {
                path,
                heading,
                goal,
                goal_heading,
                reached_after,
                ends_at_goal,
                final_distance,
                final_linf,
                bodies,
                subgoals: vec![],
                checkpoints: None,
            }
        })
        .collect();
    Ok((spec, episodes))
}

/// Checkpoints drawn: as many as the high level has meta-steps, at most this many.
const MAX_LANDMARKS: usize = 12;

/// `n` deterministic episodes of a hierarchical run: the high level's mode every meta-step, the
/// low-level path of the frozen GCP in between. Returns the low-level view of the task (its
/// horizon in low-level steps), the episodes and the first checkpoints.
pub(super) fn roll_out_hierarchical(
    cfg: &TrainConfig,
    policy: &Policy,
    params: &[f32],
    view: &View,
    n: usize,
    seed: u64,
) -> Result<(EnvSpec, Vec<Episode>, Vec<Landmark>)> {
    use arcrl_shared::env::commanded::{Commanded, Commander};
    use arcrl_shared::env::sequence::Checkpoints;
    use arcrl_shared::env::{make_sequence, Env};
    let env_config = eval_env_config(cfg);
    let dir = env_config.commander.clone().expect("a hierarchical run");
    let commander = Commander::shared(Path::new(&dir))?;
    let low = make_sequence(&cfg.env, &env_config)?;
    let (low_spec, checkpoints) = (low.spec().clone(), low.checkpoints().clone());
    let meta_step = commander.spec.meta_step;
    let [px, py] = view.pos;
    let mut envs = (0..n)
        .map(|_| Ok(Commanded::new(make_sequence(&cfg.env, &env_config)?, commander.clone())?))
        .collect::<Result<Vec<_>>>()?;
    let spec = envs[0].spec().clone();
    if policy.input_dim() != spec.state_dim || policy.act_dim != spec.action_dim {
        bail!(
            "the high-level policy takes {} inputs and gives {} actions; the task has state {} and action {}",
            policy.input_dim(),
            policy.act_dim,
            spec.state_dim,
            spec.action_dim
        );
    }
    let sd = spec.state_dim;
    let mut work = arcrl_shared::nn::MlpWork::default();
    let (mut out, mut action) = (vec![0.0; policy.output_dim()], vec![0.0; spec.action_dim]);
    let episodes = envs
        .iter_mut()
        .enumerate()
        .map(|(i, env)| {
            let mut rng = arcrl_shared::rng::Rng::stream(seed, i as u64);
            let (mut s, mut next) = (vec![0.0; sd], vec![0.0; sd]);
            env.reset(&mut rng, &mut s);
            let mut path = vec![(s[px] as f64, s[py] as f64)];
            let (mut subgoals, mut reached) = (vec![], 0.0f32);
            for t in 0..spec.horizon {
                policy.forward(params, &s, 1, &mut work, &mut out);
                policy.mode(&out, &mut action);
                reached += env.step(&action, &[], &mut next)?.reward;
                let g = env.last_goal();
                subgoals.push((t * meta_step, (g[px] as f64, g[py] as f64)));
                path.extend(env.last_trace().chunks(sd).map(|r| (r[px] as f64, r[py] as f64)));
                std::mem::swap(&mut s, &mut next);
            }
            Ok(Episode {
                path,
                heading: vec![],
                goal: None,
                goal_heading: None,
                reached_after: None,
                ends_at_goal: false,
                final_distance: None,
                final_linf: None,
                bodies: vec![],
                subgoals,
                checkpoints: Some(reached.round() as usize),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let shown = spec.horizon.clamp(1, MAX_LANDMARKS);
    let landmarks = match checkpoints {
        Checkpoints::Waypoints { points, radius } => points
            .iter()
            .take(shown)
            .enumerate()
            .map(|(k, p)| Landmark {
                at: (p[0] as f64, p[1] as f64),
                radius: Some(radius as f64),
                label: (k + 1).to_string(),
            })
            .collect(),
        Checkpoints::Rooms(rooms) => {
            let h = view.border.map_or(1.0, |(h, _)| h as f64);
            (0..4)
                .filter_map(|room| {
                    let ks: Vec<String> =
                        (0..shown).filter(|&k| rooms[k] == room).map(|k| (k + 1).to_string()).collect();
                    let at = (
                        if room % 2 == 1 { h / 2.0 } else { -h / 2.0 },
                        if room >= 2 { h / 2.0 } else { -h / 2.0 },
                    );
                    (!ks.is_empty()).then(|| Landmark { at, radius: None, label: ks.join(" ") })
                })
                .collect()
        }
    };
    Ok((EnvSpec { horizon: spec.horizon * meta_step, ..low_spec }, episodes, landmarks))
}

/// Intervals a legged body is drawn at: the start, then every 1/4 of the episode.
pub(super) const BODY_FRAMES: usize = 4;
