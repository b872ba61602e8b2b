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
//!
//! `scene` is what the environment looks like from above (walls, discs, border), `episodes`
//! rolls the policy out and records what each episode did, `drawing` draws the panel, the legend
//! and the frames on the chart helpers of [`crate::analysis::draw`].

mod drawing;
mod episodes;
mod scene;

pub use episodes::{Episode, Landmark};
pub use scene::{obstacles, Shape};

use anyhow::{bail, Context, Result};
use arcrl_shared::config::{self, PolicyInput};
use arcrl_shared::env::EnvSpec;
use arcrl_shared::nn::checkpoint::load_policy;
use arcrl_shared::rollout::InputMap;
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use drawing::{draw_gif, draw_png};
use episodes::{roll_out, roll_out_hierarchical, run_phi};
use scene::{view, View};
use std::path::PathBuf;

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
    #[allow(rustdoc::invalid_html_tags)] // `<run dir>` is --help text, not HTML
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
/// Heading ticks per episode along a path (wheeled).
const HEADING_TICKS: usize = 25;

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

impl Scene {
    fn heading_drawn(&self) -> bool {
        self.episodes.iter().any(|e| !e.heading.is_empty())
    }
}

#[cfg(test)]
mod tests {
    use super::drawing::PNG_SIZE;
    use super::*;
    use arcrl_shared::env::make_env;
    use arcrl_shared::env::EnvConfig;
    use arcrl_shared::nn::checkpoint::save_policy;
    use arcrl_shared::nn::Policy;
    use arcrl_shared::rng::Rng;
    use std::path::Path;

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
