//! `arcrl render <run dir>`: what a run's policy does, drawn. Runs a few deterministic
//! (mean-action) evaluation episodes of the run's environment and task exactly as configured, and
//! draws them top-down in metres, equal aspect, as a PNG (`plots/render.png`) and an animated GIF
//! (`plots/render.gif`).
//!
//! One panel shows every episode at once, each in its own colour: its path, its start (filled
//! dot), its end (ring), and its goal as the box the success test accepts. Success is
//! `‖s − g‖∞ < ε`, so the accepted positions are a square of half side ε around the goal, not a
//! disc: a path that enters the box has reached the goal in (x, y) — for nav2d exactly, for the
//! wheeled car and the ant when the rest of the state (heading, speeds, pose) is within ε as well.
//! The legend column beside the panel gives each episode's outcome. Walls are drawn from the
//! environment's own layout ([`obstacles`]), the region's border in grey; the wheeled car's
//! heading as short ticks along its path; the ant as its torso's path.
//!
//! The GIF is the same panel over time: one frame every `--frame-every` steps (and the last step),
//! each path drawn up to that step with the agent's position marked, a goal box filled once its
//! episode has reached it.
//!
//! A hierarchical run (`hrl.scheme` latent, cluster or state) draws the low-level path the frozen
//! GCP took, a cross at each goal the high level commanded it with (ψ(z), a cluster member, a state)
//! and the task's first checkpoints (waypoints as circles of their radius, numbered; rooms with the
//! numbers of the checkpoints they hold); its outcome is the checkpoints reached.
//!
//! The episodes are the evaluator's: the same environment batch (seeded like the evaluator's,
//! episode i from stream i) rolled out by [`arcrl_shared::rollout::collect`] with the mean action,
//! so with the run's seed episode i is episode i of the run's first evaluation, and a rendering is
//! reproducible byte for byte.

use crate::draw::{colour, register_font, text, Rgb, BLACK_RGB, GREY, PALETTE};
use anyhow::{bail, Context, Result};
use arcrl_learner::update::{eval_env_config, evaluation_envs};
use arcrl_shared::config::{self, PolicyInput, TrainConfig};
use arcrl_shared::env::nav2d::{layout_blocks, Layout, Nav2d};
use arcrl_shared::env::reach_avoid::Geometry;
use arcrl_shared::env::Task;
use arcrl_shared::env::{ant, linf_distance, make_env, wheeled, EnvSpec};
use arcrl_shared::nn::checkpoint::load_policy;
use arcrl_shared::nn::{Mlp, Policy};
use arcrl_shared::phi::load_phi;
use arcrl_shared::repr::{identity_params, phi_network, Method};
use arcrl_shared::rollout::{collect, CollectWork, InputMap, RolloutLayout, RolloutView};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Arguments of `arcrl render`.
#[derive(Args, Debug, Clone)]
pub struct RenderArgs {
    /// A run directory: its config.toml and its policy snapshot checkpoints/policy.safetensors.
    pub run_dir: PathBuf,
    /// Evaluation episodes to draw, each in its own colour (episode i is the evaluator's episode i).
    #[arg(long, default_value_t = 6)]
    pub episodes: usize,
    /// Seed of the episodes' starts and goals [default: the run's seed, i.e. the episodes of the run's first evaluation].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Folder to write render.png and render.gif into [default: <run dir>/plots].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Environment steps between two GIF frames (the last step is always a frame) [default: the smallest that keeps a horizon to at most 60 frames].
    #[arg(long)]
    pub frame_every: Option<usize>,
}

/// Most frames the default `--frame-every` gives a horizon.
pub const MAX_DEFAULT_FRAMES: usize = 60;
/// Delay between GIF frames (ms).
pub const FRAME_DELAY_MS: u32 = 80;
/// Size of the PNG (px): the square panel and the legend column beside it.
const PNG_SIZE: (u32, u32) = (1080, 760);
/// Width of the PNG's legend column (px).
const LEGEND_WIDTH: u32 = 340;
/// Size of the GIF (px): the panel alone, under a one-line title.
const GIF_SIZE: (u32, u32) = (480, 480);
/// Heading ticks per episode along a path (wheeled).
const HEADING_TICKS: usize = 25;

/// Episode colours: the charts' palette without its grey (the region border's colour).
fn episode_colours() -> impl Iterator<Item = Rgb> + Clone {
    PALETTE.into_iter().filter(|c| *c != [127, 127, 127])
}

/// Colour of episode `i`.
fn episode_colour(i: usize) -> Rgb {
    episode_colours().cycle().nth(i).expect("a non-empty palette")
}

/// Something the agent cannot pass, in metres: what [`obstacles`] returns and the panel draws.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// An axis-aligned wall block `[x0, x1] × [y0, y1]`, drawn filled black.
    Block {
        /// Left face.
        x0: f32,
        /// Right face.
        x1: f32,
        /// Bottom face.
        y0: f32,
        /// Top face.
        y1: f32,
    },
    /// A disc obstacle (e.g. reach-while-avoid's disc of radius 1 m at the origin), drawn filled.
    Disc {
        /// Centre x.
        x: f32,
        /// Centre y.
        y: f32,
        /// Radius.
        r: f32,
    },
}

/// The obstacles of the run's environment, as its own layout defines them: nav2d's wall blocks,
/// wheeled-rooms' inner walls (the nav2d rooms layout in the car's region), none for the open
/// environments. The one place a new obstacle (a disc, another layout) is added to the drawing.
pub fn obstacles(cfg: &TrainConfig) -> Result<Vec<Shape>> {
    let block = |b: &arcrl_shared::env::nav2d::Block| Shape::Block { x0: b.x0, x1: b.x1, y0: b.y0, y1: b.y1 };
    let layout_shapes: Vec<Shape> = match cfg.env.as_str() {
        "nav2d-wall" | "nav2d-rooms" => {
            let layout = if cfg.env == "nav2d-rooms" { Layout::Rooms } else { Layout::Wall };
            Nav2d::new(layout, &eval_env_config(cfg))?.blocks().iter().map(block).collect()
        }
        "wheeled-rooms" => layout_blocks(Layout::Rooms, wheeled_half(cfg), 0.0).iter().map(block).collect(),
        _ => vec![],
    };
    Ok(layout_shapes.into_iter().chain(task_disc(cfg)?).collect())
}

/// Reach-while-avoid's layout, for runs of that task.
fn task_geometry(cfg: &TrainConfig) -> Result<Option<Geometry>> {
    match cfg.env_config.task {
        Some(Task::ReachAvoid) => Ok(Some(Geometry::for_env(&cfg.env, cfg.env_config.region)?)),
        Some(Task::Waypoints | Task::RoomSequence) | None => Ok(None),
    }
}

/// Reach-while-avoid's disc, for runs of that task.
fn task_disc(cfg: &TrainConfig) -> Result<Option<Shape>> {
    Ok(task_geometry(cfg)?.map(|g| Shape::Disc {
        x: g.disc_centre[0],
        y: g.disc_centre[1],
        r: g.disc_radius,
    }))
}

/// Half side of the wheeled car's region (its boundary walls stand just outside it).
fn wheeled_half(cfg: &TrainConfig) -> f32 {
    cfg.env_config.region.unwrap_or(wheeled::DEFAULT_REGION) / 2.0
}

/// How an environment is seen from above.
#[derive(Debug, Clone)]
struct View {
    /// State (and goal) coordinates of the position drawn: the body's centre of mass.
    pos: [usize; 2],
    /// State coordinates of (cos θ, sin θ), for bodies with a heading worth drawing.
    heading: Option<[usize; 2]>,
    /// Half side of the square border drawn in grey, and what it is.
    border: Option<(f32, &'static str)>,
    /// Walls and other obstacles.
    obstacles: Vec<Shape>,
    /// Tasks whose success is a position test (reach-while-avoid): the radius around the goal
    /// position that counts as reached, drawn as a circle instead of the ε box.
    goal_radius: Option<f32>,
}

/// The top-down view of the run's environment; refuses environments with no plane to draw.
fn view(cfg: &TrainConfig) -> Result<View> {
    let env = make_env(&cfg.env, &eval_env_config(cfg))?;
    let Some(pos) = env.com_dims() else {
        bail!("render draws planar navigation (nav2d-wall, nav2d-rooms, wheeled, wheeled-rooms, ant); {} has no position in a plane", cfg.env);
    };
    let (heading, border) = match cfg.env.as_str() {
        "nav2d-wall" | "nav2d-rooms" => {
            let layout = if cfg.env == "nav2d-rooms" { Layout::Rooms } else { Layout::Wall };
            (None, Some((Nav2d::new(layout, &eval_env_config(cfg))?.half_side(), "region border (a wall)")))
        }
        "wheeled" | "wheeled-rooms" => (Some([2, 3]), Some((wheeled_half(cfg), "region border (a wall)"))),
        "ant" => {
            let half = cfg.env_config.region.unwrap_or(ant::REGION_SIDE) / 2.0;
            (None, Some((half, "area goals are drawn from")))
        }
        _ => (None, None),
    };
    let goal_radius = task_geometry(cfg)?.map(|g| g.success_radius);
    Ok(View { pos, heading, border, obstacles: obstacles(cfg)?, goal_radius })
}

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

/// Everything one drawing shows.
struct Scene {
    /// Title line.
    title: String,
    view: View,
    spec: EnvSpec,
    episodes: Vec<Episode>,
    /// Steps between heading ticks.
    tick_every: usize,
    /// A sequence task's first checkpoints.
    landmarks: Vec<Landmark>,
}

/// The default `--frame-every`: the smallest step count that gives a horizon of `horizon` steps
/// at most [`MAX_DEFAULT_FRAMES`] frames (steps 0, k, 2k, … and the last).
pub fn default_frame_every(horizon: usize) -> usize {
    horizon.div_ceil(MAX_DEFAULT_FRAMES - 1).max(1)
}

/// The steps the GIF shows: 0, `every`, 2·`every`, … and always the last step `horizon`.
pub fn frame_steps(horizon: usize, every: usize) -> Vec<usize> {
    let mut steps: Vec<usize> = (0..=horizon).step_by(every.max(1)).collect();
    if steps.last() != Some(&horizon) {
        steps.push(horizon);
    }
    steps
}

/// What [`render`] wrote and saw.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// The PNG.
    pub png: PathBuf,
    /// The GIF.
    pub gif: PathBuf,
    /// Frames in the GIF.
    pub frames: usize,
    /// The episodes drawn.
    pub episodes: Vec<Episode>,
}

/// Runs `arcrl render`: draws, then prints the files written and each episode's outcome.
pub fn run(args: RenderArgs) -> Result<()> {
    let r = render(&args)?;
    for (i, e) in r.episodes.iter().enumerate() {
        let linf = e.final_linf.map_or(String::new(), |d| format!(", final ‖s − g‖∞ {d:.3}"));
        println!("episode {}: {}{linf}", i + 1, e.outcome());
    }
    println!("wrote {}", r.png.display());
    println!("wrote {} ({} frames)", r.gif.display(), r.frames);
    Ok(())
}

/// Loads the run, rolls out the episodes and writes the PNG and the GIF.
pub fn render(args: &RenderArgs) -> Result<Rendered> {
    let scene = prepare(args)?;
    let out = args.out.clone().unwrap_or_else(|| RunDir::new(&args.run_dir).plots());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let (png, gif) = (out.join("render.png"), out.join("render.gif"));
    draw_png(&png, &scene).with_context(|| format!("drawing {}", png.display()))?;
    let every = args.frame_every.unwrap_or_else(|| default_frame_every(scene.spec.horizon));
    let frames = draw_gif(&gif, &scene, every).with_context(|| format!("drawing {}", gif.display()))?;
    Ok(Rendered { png, gif, frames, episodes: scene.episodes })
}

/// Checks the arguments, loads the run (refusing a missing or damaged config or policy, or a
/// policy that does not fit the environment) and rolls out the episodes.
fn prepare(args: &RenderArgs) -> Result<Scene> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if args.frame_every == Some(0) {
        bail!("--frame-every must be at least 1 step");
    }
    let run = RunDir::new(&args.run_dir);
    let cfg_path = run.config();
    if !cfg_path.is_file() {
        bail!("{} is missing: not a run directory", cfg_path.display());
    }
    let cfg = config::load(&cfg_path.display().to_string(), &[])
        .with_context(|| format!("reading the run's config {}", cfg_path.display()))?;
    let policy_path = run.policy();
    if !policy_path.is_file() {
        bail!("{} is missing: the run has no policy snapshot to render", policy_path.display());
    }
    let (policy, params, version) =
        load_policy(&policy_path).with_context(|| format!("reading the policy {}", policy_path.display()))?;
    let input_phi = match cfg.policy_input {
        PolicyInput::Phi => Some(run_phi(&run, &cfg)?),
        _ => None,
    };
    let phi = input_phi.as_ref().map(|(net, p)| (net, p.as_slice()));
    let inputs = InputMap::of(cfg.policy_input, phi).expect("a run that sees φ(s) has its φ loaded");
    let view = view(&cfg)?;
    let seed = args.seed.unwrap_or(cfg.seed);
    let (spec, episodes, landmarks) = match &cfg.env_config.commander {
        Some(_) => roll_out_hierarchical(&cfg, &policy, &params, &view, args.episodes, seed)?,
        None => {
            let (spec, episodes) =
                roll_out(&cfg, &policy, &params, inputs, &policy_path, &view, args.episodes, seed)?;
            (spec, episodes, vec![])
        }
    };

    let run_name = std::fs::canonicalize(&args.run_dir)
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| args.run_dir.display().to_string());
    let reached = episodes.iter().filter(|e| e.reached_after.is_some()).count();
    let title = match cfg.env_config.commander {
        Some(_) => {
            let total: usize = episodes.iter().filter_map(|e| e.checkpoints).sum();
            format!(
                "{}, run {run_name}, high level v{version}: {:.1} checkpoints an episode (seed {seed})",
                cfg.env,
                total as f64 / episodes.len() as f64
            )
        }
        None => format!(
            "{}, run {run_name}, policy v{version}: {reached}/{} reached (seed {seed})",
            cfg.env,
            episodes.len()
        ),
    };
    let tick_every = spec.horizon.div_ceil(HEADING_TICKS).max(1);
    Ok(Scene { title, view, spec, episodes, tick_every, landmarks })
}

/// The φ a run's policy sees states through: the run's frozen `checkpoints/phi.safetensors`
/// (the identity for the `state` representation).
fn run_phi(run: &RunDir, cfg: &TrainConfig) -> Result<(Mlp, Vec<f32>)> {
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
fn roll_out(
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
fn roll_out_hierarchical(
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
const BODY_FRAMES: usize = 4;

// ---- drawing ----

/// Sizes of one panel's parts, for the large PNG or the small GIF.
struct Sizes {
    tick_font: u32,
    axis_font: u32,
    x_label_area: u32,
    y_label_area: u32,
    line: u32,
    dot: i32,
}

const PNG_SIZES: Sizes =
    Sizes { tick_font: 14, axis_font: 16, x_label_area: 44, y_label_area: 56, line: 2, dot: 6 };
const GIF_SIZES: Sizes =
    Sizes { tick_font: 11, axis_font: 12, x_label_area: 32, y_label_area: 40, line: 2, dot: 4 };

/// Tick labels with as many decimals as the spacing of about six ticks over `range` needs.
fn tick_format(range: &Range<f64>) -> impl Fn(&f64) -> String {
    let spacing = ((range.end - range.start) / 6.0).max(1e-9);
    let decimals = (-spacing.log10()).ceil().clamp(0.0, 4.0) as usize;
    move |&v| {
        let s = format!("{v:.decimals$}");
        if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
            "0".to_string()
        } else {
            s
        }
    }
}

/// The box the panel shows: the border, every obstacle, path and goal box, padded by 4 %.
fn extent(scene: &Scene) -> (Range<f64>, Range<f64>) {
    let eps = scene.view.goal_radius.unwrap_or(scene.spec.epsilon) as f64;
    let mut pts: Vec<(f64, f64)> = vec![];
    if let Some((h, _)) = scene.view.border {
        pts.extend([(-h as f64, -h as f64), (h as f64, h as f64)]);
    }
    for s in &scene.view.obstacles {
        match *s {
            Shape::Block { x0, x1, y0, y1 } => pts.extend([(x0 as f64, y0 as f64), (x1 as f64, y1 as f64)]),
            Shape::Disc { x, y, r } => {
                pts.extend([((x - r) as f64, (y - r) as f64), ((x + r) as f64, (y + r) as f64)])
            }
        }
    }
    for e in &scene.episodes {
        pts.extend(e.path.iter().copied());
        if let Some((gx, gy)) = e.goal {
            pts.extend([(gx - eps, gy - eps), (gx + eps, gy + eps)]);
        }
    }
    let pts = pts.into_iter().filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
    }
    let pad = |lo: f64, hi: f64| {
        let m = 0.04 * (hi - lo).max(1e-3);
        lo - m..hi + m
    };
    (pad(x0, x1), pad(y0, y1))
}

/// Widens the shorter side of `(xs, ys)` about its middle so that a metre is as many pixels on
/// both axes of a plot area of `(w, h)` pixels.
fn equal_aspect((xs, ys): (Range<f64>, Range<f64>), (w, h): (u32, u32)) -> (Range<f64>, Range<f64>) {
    let per_px = ((xs.end - xs.start) / w.max(1) as f64).max((ys.end - ys.start) / h.max(1) as f64);
    let widen = |r: Range<f64>, px: u32| {
        let (mid, half) = ((r.start + r.end) / 2.0, per_px * px as f64 / 2.0);
        mid - half..mid + half
    };
    (widen(xs, w), widen(ys, h))
}

fn chart_builder<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    sizes: &Sizes,
) -> ChartBuilder<'a, 'b, BitMapBackend<'b>> {
    let mut b = ChartBuilder::on(area);
    b.margin(8).margin_right(16).x_label_area_size(sizes.x_label_area).y_label_area_size(sizes.y_label_area);
    b
}

/// A closed polygon approximating the circle of radius `r` about `(x, y)`, in metres.
fn circle_points(x: f64, y: f64, r: f64) -> Vec<(f64, f64)> {
    (0..=64)
        .map(|k| {
            let a = k as f64 / 64.0 * std::f64::consts::TAU;
            (x + r * a.cos(), y + r * a.sin())
        })
        .collect()
}

/// The outline of the box of half side `h` about `(x, y)`, closed.
fn box_points(x: f64, y: f64, h: f64) -> Vec<(f64, f64)> {
    vec![(x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h), (x - h, y - h)]
}

/// Draws the scene on `area` as it stands after step `upto`: obstacles, border, goal boxes (filled
/// once reached), paths up to `upto` with the heading ticks passed, starts, and the agents'
/// positions at `upto` (a ring at the end of a finished episode, a dot while it runs).
fn draw_panel(
    area: &DrawingArea<BitMapBackend, Shift>,
    scene: &Scene,
    upto: usize,
    sizes: &Sizes,
) -> Result<()> {
    let px =
        chart_builder(area, sizes).build_cartesian_2d(0.0..1.0, 0.0..1.0)?.plotting_area().dim_in_pixel();
    let (xs, ys) = equal_aspect(extent(scene), px);
    let mut ctx = chart_builder(area, sizes).build_cartesian_2d(xs, ys)?;
    draw_mesh(&mut ctx, sizes)?;
    let eps = scene.spec.epsilon as f64;
    let final_step = upto >= scene.spec.horizon;
    for s in &scene.view.obstacles {
        match *s {
            Shape::Block { x0, x1, y0, y1 } => {
                let corners = [(x0 as f64, y0 as f64), (x1 as f64, y1 as f64)];
                ctx.draw_series(std::iter::once(Rectangle::new(corners, BLACK.filled())))?;
            }
            Shape::Disc { x, y, r } => {
                let pts = circle_points(x as f64, y as f64, r as f64);
                ctx.draw_series(std::iter::once(Polygon::new(pts, RGBColor(70, 70, 70).filled())))?;
            }
        }
    }
    if let Some((h, _)) = scene.view.border {
        let style = colour(GREY).stroke_width(2);
        ctx.draw_series(std::iter::once(PathElement::new(box_points(0.0, 0.0, h as f64), style)))?;
    }
    for l in &scene.landmarks {
        if let Some(r) = l.radius {
            let ring = PathElement::new(circle_points(l.at.0, l.at.1, r), colour(GREY).stroke_width(2));
            ctx.draw_series(std::iter::once(ring))?;
        }
        let label = text(if l.radius.is_some() { 13 } else { 18 }).pos(Pos::new(HPos::Center, VPos::Center));
        ctx.draw_series(std::iter::once(Text::new(l.label.clone(), l.at, label)))?;
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        let given = e.subgoals.iter().filter(|(t, _)| *t <= upto);
        ctx.draw_series(given.map(|(_, g)| Cross::new(*g, sizes.dot + 1, c.stroke_width(2))))?;
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        if let Some((gx, gy)) = e.goal {
            let reached = e.reached_after.is_some_and(|t| t <= upto);
            let outline = match scene.view.goal_radius {
                Some(r) => circle_points(gx, gy, r as f64),
                None => box_points(gx, gy, eps),
            };
            if reached {
                ctx.draw_series(std::iter::once(Polygon::new(outline.clone(), c.mix(0.3).filled())))?;
            }
            ctx.draw_series(std::iter::once(PathElement::new(outline, c.stroke_width(2))))?;
            ctx.draw_series(std::iter::once(Cross::new((gx, gy), sizes.dot, c.stroke_width(2))))?;
            if let Some((hc, hs)) = e.goal_heading {
                let len = 1.8 * tick_length(scene);
                let nose =
                    PathElement::new(vec![(gx, gy), (gx + len * hc, gy + len * hs)], c.stroke_width(2));
                ctx.draw_series(std::iter::once(nose))?;
            }
        }
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        let now = upto.min(e.path.len() - 1);
        ctx.draw_series(LineSeries::new(e.path[..=now].iter().copied(), c.stroke_width(sizes.line)))?;
        for (_, limbs) in e.bodies.iter().filter(|(t, _)| *t <= upto) {
            for [a, b] in limbs {
                let seg = vec![(a[0] as f64, a[1] as f64), (b[0] as f64, b[1] as f64)];
                ctx.draw_series(std::iter::once(PathElement::new(seg, c.mix(0.8).stroke_width(2))))?;
            }
        }
        if !e.heading.is_empty() {
            let len = tick_length(scene);
            let ticks = (0..=now).step_by(scene.tick_every).map(|t| {
                let ((x, y), (hc, hs)) = (e.path[t], e.heading[t]);
                PathElement::new(vec![(x, y), (x + len * hc, y + len * hs)], c.stroke_width(2))
            });
            ctx.draw_series(ticks)?;
        }
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        let now = upto.min(e.path.len() - 1);
        ctx.draw_series(std::iter::once(Circle::new(e.path[0], sizes.dot, c.filled())))?;
        let p = e.path[now];
        if final_step {
            ctx.draw_series(std::iter::once(Circle::new(p, sizes.dot + 1, c.stroke_width(2))))?;
        } else {
            ctx.draw_series(std::iter::once(Circle::new(p, sizes.dot + 1, c.filled())))?;
            ctx.draw_series(std::iter::once(Circle::new(p, sizes.dot + 1, BLACK.stroke_width(1))))?;
            if !e.heading.is_empty() {
                let (len, (hc, hs)) = (1.8 * tick_length(scene), e.heading[now]);
                let nose = PathElement::new(vec![p, (p.0 + len * hc, p.1 + len * hs)], BLACK.stroke_width(2));
                ctx.draw_series(std::iter::once(nose))?;
            }
        }
    }
    Ok(())
}

/// Length (m) of a heading tick: 5 % of the border's side (or of the view's width without one).
fn tick_length(scene: &Scene) -> f64 {
    match scene.view.border {
        Some((h, _)) => 0.1 * h as f64,
        None => {
            let (xs, _) = extent(scene);
            0.05 * (xs.end - xs.start)
        }
    }
}

/// Grid, ticks and axis names (metres).
fn draw_mesh(
    ctx: &mut ChartContext<BitMapBackend, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    sizes: &Sizes,
) -> Result<()> {
    let (x_tick, y_tick) = (tick_format(&ctx.x_range()), tick_format(&ctx.y_range()));
    ctx.configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .x_label_formatter(&x_tick)
        .y_label_formatter(&y_tick)
        .x_labels(7)
        .y_labels(7)
        .max_light_lines(1)
        .bold_line_style(RGBColor(230, 230, 230))
        .light_line_style(RGBColor(245, 245, 245))
        .axis_style(RGBColor(60, 60, 60))
        .label_style(text(sizes.tick_font).color(&RGBColor(70, 70, 70)))
        .axis_desc_style(text(sizes.axis_font))
        .draw()?;
    Ok(())
}

/// How a legend row is marked.
enum Key {
    Line(Rgb),
    Dot,
    Ring,
    GoalBox,
    Wall,
    Disc,
    Border,
    Tick,
    Limbs,
    Subgoal,
    /// No mark: the row continues the one above.
    Continued,
}

/// The legend column: one row per episode (its colour and outcome), then what the marks mean.
fn draw_legend(area: &DrawingArea<BitMapBackend, Shift>, scene: &Scene) -> Result<()> {
    const ROW: i32 = 24;
    const MAX_EPISODE_ROWS: usize = 14;
    let mut rows: Vec<(Key, String)> = vec![];
    for (i, e) in scene.episodes.iter().enumerate().take(MAX_EPISODE_ROWS) {
        rows.push((Key::Line(episode_colour(i)), format!("{}: {}", i + 1, e.outcome())));
    }
    if scene.episodes.len() > MAX_EPISODE_ROWS {
        let rest = &scene.episodes[MAX_EPISODE_ROWS..];
        let reached = rest.iter().filter(|e| e.reached_after.is_some()).count();
        rows.push((
            Key::Line(GREY),
            format!("{}–{}: {reached} reached", MAX_EPISODE_ROWS + 1, scene.episodes.len()),
        ));
    }
    let eps = scene.spec.epsilon;
    let mut key: Vec<(Key, String)> = vec![(Key::Dot, "start".into()), (Key::Ring, "end".into())];
    if let (Some(r), true) = (scene.view.goal_radius, scene.episodes.iter().any(|e| e.goal.is_some())) {
        key.push((Key::GoalBox, format!("goal, reached within {r:.2} m")));
        key.push((Key::Continued, "(filled once reached)".into()));
    } else if scene.episodes.iter().any(|e| e.goal.is_some()) {
        key.push((Key::GoalBox, format!("goal, box |x − gx|, |y − gy| < ε = {eps}")));
        if scene.spec.state_dim > 2 {
            key.push((Key::Continued, "(reached: all of ‖s − g‖∞ < ε)".into()));
        } else {
            key.push((Key::Continued, "(filled once reached)".into()));
        }
    }
    if scene.view.obstacles.iter().any(|s| matches!(s, Shape::Block { .. })) {
        key.push((Key::Wall, "wall".into()));
    }
    if scene.view.obstacles.iter().any(|s| matches!(s, Shape::Disc { .. })) {
        let what =
            if scene.view.goal_radius.is_some() { "disc to avoid (−4 a step inside)" } else { "obstacle" };
        key.push((Key::Disc, what.into()));
    }
    if let Some((h, what)) = scene.view.border {
        key.push((Key::Border, format!("{what}, ±{h} m")));
    }
    if scene.heading_drawn() {
        key.push((Key::Tick, format!("heading, every {} steps (and the goal's)", scene.tick_every)));
    }
    if scene.episodes.iter().any(|e| !e.bodies.is_empty()) {
        key.push((Key::Limbs, format!("episode 1's legs, at the start and every 1/{BODY_FRAMES}")));
    }
    if scene.episodes.iter().any(|e| !e.subgoals.is_empty()) {
        key.push((Key::Subgoal, "goal the high level commanded".into()));
        key.push((Key::Continued, "(the GCP then acts for a meta-step)".into()));
    }
    if !scene.landmarks.is_empty() {
        let what = if scene.landmarks.iter().any(|l| l.radius.is_some()) {
            "waypoint k (reached in its circle)"
        } else {
            "checkpoints k of each room"
        };
        key.push((Key::Continued, format!("numbers: {what}")));
    }
    let style = text(15);
    let mut y = 22;
    area.draw_text("episodes (mean action)", &text(16).pos(Pos::new(HPos::Left, VPos::Center)), (8, y))?;
    y += ROW;
    let draw_row = |y: i32, k: &Key, label: &str| -> Result<()> {
        let (x, m) = (14, 22);
        let black = colour(BLACK_RGB);
        match k {
            Key::Line(c) => {
                area.draw(&PathElement::new(vec![(x, y), (x + m, y)], colour(*c).stroke_width(3)))?
            }
            Key::Dot => area.draw(&Circle::new((x + m / 2, y), 5, black.filled()))?,
            Key::Ring => area.draw(&Circle::new((x + m / 2, y), 6, black.stroke_width(2)))?,
            Key::GoalBox => {
                area.draw(&Rectangle::new([(x + 3, y - 8), (x + m - 3, y + 8)], black.stroke_width(2)))?;
                area.draw(&Cross::new((x + m / 2, y), 4, black.stroke_width(2)))?
            }
            Key::Continued => {}
            Key::Subgoal => area.draw(&Cross::new((x + m / 2, y), 6, black.stroke_width(2)))?,
            Key::Wall => area.draw(&Rectangle::new([(x, y - 5), (x + m, y + 5)], black.filled()))?,
            Key::Disc => area.draw(&Circle::new((x + m / 2, y), 8, RGBColor(70, 70, 70).filled()))?,
            Key::Border => {
                area.draw(&PathElement::new(vec![(x, y), (x + m, y)], colour(GREY).stroke_width(2)))?
            }
            Key::Limbs => {
                for (dx, dy) in [(-8, -6), (8, -6), (-8, 6), (8, 6)] {
                    let c = (x + m / 2, y);
                    area.draw(&PathElement::new(vec![c, (c.0 + dx, c.1 + dy)], black.stroke_width(2)))?;
                }
            }
            Key::Tick => {
                area.draw(&PathElement::new(vec![(x, y + 6), (x + m, y + 6)], black.stroke_width(1)))?;
                for dx in [3, 11, 19] {
                    area.draw(&PathElement::new(
                        vec![(x + dx, y + 6), (x + dx + 4, y - 6)],
                        black.stroke_width(2),
                    ))?;
                }
            }
        }
        area.draw_text(label, &style.pos(Pos::new(HPos::Left, VPos::Center)), (x + m + 10, y))?;
        Ok(())
    };
    for (k, label) in &rows {
        draw_row(y, k, label)?;
        y += ROW;
    }
    y += ROW / 2;
    area.draw_text("key", &text(16).pos(Pos::new(HPos::Left, VPos::Center)), (8, y))?;
    y += ROW;
    for (k, label) in &key {
        draw_row(y, k, label)?;
        y += ROW;
    }
    Ok(())
}

impl Scene {
    fn heading_drawn(&self) -> bool {
        self.episodes.iter().any(|e| !e.heading.is_empty())
    }
}

/// The PNG: title, the panel at the end of the episodes, the legend column.
fn draw_png(path: &Path, scene: &Scene) -> Result<()> {
    register_font()?;
    let root = BitMapBackend::new(path, PNG_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let body = root.margin(6, 4, 4, 4).titled(&scene.title, text(20))?;
    let (panel, legend) = body.split_horizontally(PNG_SIZE.0 - LEGEND_WIDTH);
    draw_panel(&panel, scene, scene.spec.horizon, &PNG_SIZES)?;
    draw_legend(&legend.margin(30, 0, 0, 0), scene)?;
    root.present()?;
    Ok(())
}

/// The GIF: one frame per step of [`frame_steps`], each the panel after that step under a line
/// saying which step it is and how many episodes have reached their goal; returns the frame count.
fn draw_gif(path: &Path, scene: &Scene, every: usize) -> Result<usize> {
    register_font()?;
    let root = BitMapBackend::gif(path, GIF_SIZE, FRAME_DELAY_MS)?.into_drawing_area();
    let steps = frame_steps(scene.spec.horizon, every);
    for &t in &steps {
        draw_frame(&root, scene, t)?;
        root.present()?;
    }
    Ok(steps.len())
}

/// One GIF frame on `root`: the panel after step `t` under a line saying which step it is and how
/// many episodes have reached their goal by then.
fn draw_frame(root: &DrawingArea<BitMapBackend, Shift>, scene: &Scene, t: usize) -> Result<()> {
    root.fill(&WHITE)?;
    let name = scene.title.split(':').next().unwrap_or_default();
    let reached = scene.episodes.iter().filter(|e| e.reached_after.is_some_and(|r| r <= t)).count();
    let line = format!("{name}: step {t}/{}, {reached}/{} reached", scene.spec.horizon, scene.episodes.len());
    let body = root.margin(4, 2, 2, 2).titled(&line, text(13))?;
    draw_panel(&body, scene, t, &GIF_SIZES)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::env::EnvConfig;
    use arcrl_shared::nn::checkpoint::save_policy;
    use arcrl_shared::rng::Rng;

    /// A run directory holding a nav2d-wall config (horizon `horizon`) and a fresh policy with
    /// `input_dim` inputs.
    fn fresh_run(horizon: usize, input_dim: usize) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        let cfg = config::load("nav2d-wall", &[format!("env_config.horizon={horizon}")]).unwrap();
        std::fs::write(run.config(), toml::to_string(&cfg).unwrap()).unwrap();
        std::fs::create_dir_all(run.checkpoints()).unwrap();
        let policy = Policy::gaussian(input_dim, 2, &cfg.policy_hidden);
        let params = policy.init(&mut Rng::new(3));
        save_policy(&run.policy(), &policy, &params, 7).unwrap();
        dir
    }

    fn args(dir: &Path) -> RenderArgs {
        RenderArgs { run_dir: dir.into(), episodes: 3, seed: None, out: None, frame_every: Some(4) }
    }

    /// Image descriptors in a GIF: its frames (walks the block structure, so no pixel byte is
    /// mistaken for a descriptor).
    fn gif_frames(bytes: &[u8]) -> usize {
        let table = |flags: u8| if flags & 0x80 != 0 { 3 << ((flags & 7) + 1) } else { 0 };
        let skip_sub_blocks = |mut i: usize| {
            while bytes[i] != 0 {
                i += bytes[i] as usize + 1;
            }
            i + 1
        };
        let (mut i, mut frames) = (13 + table(bytes[10]), 0);
        loop {
            match bytes[i] {
                0x21 => i = skip_sub_blocks(i + 2),
                0x2c => {
                    frames += 1;
                    i += 10 + table(bytes[i + 9]);
                    i = skip_sub_blocks(i + 1); // LZW minimum code size, then the data
                }
                0x3b => return frames,
                b => panic!("unexpected GIF block 0x{b:02x} at {i}"),
            }
        }
    }

    #[test]
    fn a_fresh_policy_renders_a_png_and_a_gif_of_its_episodes() {
        let dir = fresh_run(20, 4);
        let r = render(&args(dir.path())).unwrap();
        assert_eq!(r.png, dir.path().join("plots/render.png"));
        assert_eq!(r.episodes.len(), 3);
        for e in &r.episodes {
            assert_eq!(e.path.len(), 21);
            assert!(e.path.iter().all(|(x, y)| x.abs() <= 1.0 && y.abs() <= 1.0), "inside the 2 m square");
        }
        let decoder = png::Decoder::new(std::fs::File::open(&r.png).unwrap());
        let mut reader = decoder.read_info().unwrap();
        let mut pixels = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut pixels).unwrap();
        assert_eq!((info.width, info.height), PNG_SIZE);
        assert!(pixels.iter().any(|&p| p != 255), "something is drawn");
        let gif = std::fs::read(&r.gif).unwrap();
        assert!(gif.starts_with(b"GIF89a") || gif.starts_with(b"GIF87a"), "GIF magic");
        // Steps 0, 4, 8, 12, 16, 20.
        assert_eq!((r.frames, gif_frames(&gif)), (6, 6));
    }

    #[test]
    fn the_same_seed_draws_the_same_png_and_another_seed_other_episodes() {
        let dir = fresh_run(10, 4);
        let out = |name: &str| dir.path().join(name);
        let mut a = args(dir.path());
        a.out = Some(out("a"));
        let first = render(&a).unwrap();
        a.out = Some(out("b"));
        let second = render(&a).unwrap();
        assert_eq!(std::fs::read(&first.png).unwrap(), std::fs::read(&second.png).unwrap());
        assert_eq!(std::fs::read(&first.gif).unwrap(), std::fs::read(&second.gif).unwrap());
        a.seed = Some(99);
        a.out = Some(out("c"));
        assert_ne!(render(&a).unwrap().episodes, first.episodes);
    }

    #[test]
    fn a_missing_policy_is_refused_naming_the_file() {
        let dir = fresh_run(10, 4);
        std::fs::remove_file(RunDir::new(dir.path()).policy()).unwrap();
        let e = format!("{:#}", render(&args(dir.path())).unwrap_err());
        assert!(e.contains("checkpoints/policy.safetensors") && e.contains("missing"), "{e}");
        let empty = tempfile::tempdir().unwrap();
        let e = format!("{:#}", render(&args(empty.path())).unwrap_err());
        assert!(e.contains("config.toml"), "{e}");
    }

    #[test]
    fn a_damaged_policy_is_refused_naming_the_file() {
        let dir = fresh_run(10, 4);
        std::fs::write(RunDir::new(dir.path()).policy(), b"not safetensors").unwrap();
        let e = format!("{:#}", render(&args(dir.path())).unwrap_err());
        assert!(e.contains("policy.safetensors"), "{e}");
    }

    #[test]
    fn a_policy_of_the_wrong_input_dimension_is_refused_with_both_dimensions() {
        let dir = fresh_run(10, 6);
        let e = format!("{:#}", render(&args(dir.path())).unwrap_err());
        assert!(e.contains("takes 6 inputs") && e.contains("needs 4 inputs (state 2 + goal 2)"), "{e}");
    }

    #[test]
    fn frames_cover_the_horizon_within_the_default_budget() {
        assert_eq!(frame_steps(10, 4), [0, 4, 8, 10]);
        assert_eq!(frame_steps(8, 4), [0, 4, 8]);
        for horizon in [1, 20, 50, 59, 60, 100, 150, 200, 1000] {
            let steps = frame_steps(horizon, default_frame_every(horizon));
            assert!(steps.len() <= MAX_DEFAULT_FRAMES, "{horizon}: {} frames", steps.len());
            assert_eq!((steps[0], *steps.last().unwrap()), (0, horizon));
        }
        assert_eq!(default_frame_every(50), 1, "short horizons: every step");
    }

    #[test]
    fn walls_come_from_the_layouts_and_discs_are_drawn() {
        let wall = config::load("nav2d-wall", &[]).unwrap();
        let blocks = obstacles(&wall).unwrap();
        assert_eq!(blocks.len(), 2);
        assert!(
            matches!(blocks[0], Shape::Block { x0, x1, .. } if x0 < 0.0 && x1 > 0.0),
            "the divider at x = 0"
        );
        let rooms = config::load("wheeled-rooms", &[]).unwrap();
        assert_eq!(obstacles(&rooms).unwrap().len(), 6);
        assert!(obstacles(&config::load("wheeled", &[]).unwrap()).unwrap().is_empty());
        // A disc obstacle draws (the reach-while-avoid task adds one in `obstacles`).
        let mut v = view(&wall).unwrap();
        v.obstacles.push(Shape::Disc { x: 0.0, y: 0.0, r: 0.5 });
        let spec = make_env("nav2d-wall", &EnvConfig::default()).unwrap().spec().clone();
        let e = Episode {
            path: vec![(-0.5, -0.5), (-0.4, -0.5)],
            heading: vec![],
            goal: Some((0.5, 0.5)),
            goal_heading: None,
            reached_after: None,
            ends_at_goal: false,
            final_distance: Some(1.3),
            final_linf: Some(0.9),
            bodies: vec![(1, vec![[[-0.4, -0.5], [-0.2, -0.3]]])],
            subgoals: vec![(0, (0.2, 0.2))],
            checkpoints: None,
        };
        let landmarks = vec![Landmark { at: (0.5, 0.5), radius: Some(0.1), label: "1".into() }];
        let scene = Scene { title: "t".into(), view: v, spec, episodes: vec![e], tick_every: 1, landmarks };
        let dir = tempfile::tempdir().unwrap();
        draw_png(&dir.path().join("d.png"), &scene).unwrap();
    }

    #[test]
    fn pendulum_is_refused_for_having_no_plane() {
        let e = view(&config::load("pendulum", &[]).unwrap()).unwrap_err().to_string();
        assert!(e.contains("pendulum"), "{e}");
    }

    #[test]
    fn reach_while_avoid_draws_its_disc_and_a_round_goal() {
        let cfg = config::load("features-wheeled", &[]).unwrap();
        let v = view(&cfg).unwrap();
        assert!(matches!(v.obstacles[..], [Shape::Disc { x: 0.0, y: 0.0, r }] if (r - 0.6).abs() < 1e-6));
        assert!(v.goal_radius.is_some_and(|r| (r - 0.3).abs() < 1e-6));
        // The plain car has neither.
        let plain = view(&config::load("wheeled", &[]).unwrap()).unwrap();
        assert!(plain.obstacles.is_empty() && plain.goal_radius.is_none());
    }
}
