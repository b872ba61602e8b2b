//! Run configuration, the one vocabulary of settings every process reads: the hyperparameters of
//! a run, each documented where it is declared, and (in [`load`]) the presets shipped in
//! `shared/presets/<preset>.toml` (also reachable as `deploy/configs/`), `--set key=value`
//! overrides and validation that names the offending key.

mod load;
mod methods;
mod process;

pub use load::{load, preset_names, ConfigError};
pub use methods::{MpcConfig, PpocConfig, VimeConfig};
pub use process::ProcessArgs;

use crate::env::EnvConfig;
use crate::repr::ReprConfig;
use serde::{Deserialize, Serialize};

/// Everything a training run needs; every field documented where it is declared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Environment preset name (see `arcrl bench envs`).
    pub env: String,
    /// Environment overrides (region, epsilon, horizon, shaped_reward).
    #[serde(default)]
    pub env_config: EnvConfig,
    /// Seed of every random stream of the run.
    #[serde(default)]
    pub seed: u64,
    /// TRPO iterations.
    pub iterations: usize,
    /// Trajectories collected per iteration (each a full horizon).
    pub trajectories_per_iteration: usize,
    /// Hidden widths of the policy mean network (the paper: 150-100-50).
    #[serde(default = "default_hidden")]
    pub policy_hidden: Vec<usize>,
    /// What the policy and its value baseline see of a step: `state_goal` (the GCP), `state`
    /// (s alone) or `phi` (φ(s) of the frozen φ the run's representation server serves).
    #[serde(default)]
    pub policy_input: PolicyInput,
    /// Discount factor γ.
    #[serde(default = "default_gamma")]
    pub gamma: f32,
    /// GAE λ.
    #[serde(default = "default_lambda")]
    pub lambda: f32,
    /// Evaluate the deterministic (mean-action) policy every this many iterations (0 = never).
    #[serde(default = "default_eval_every")]
    pub eval_every: usize,
    /// Episodes per evaluation (fresh uniform starts and goals).
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// Extra evaluation episodes on fixed start/goal pairs that a wall blocks (shortest free path
    /// ≥ 1.3 × the straight line), reported as `eval_blocked_success_rate`; only for environments
    /// with walls. Uniform pairs hide these: ~17 % of nav2d-wall's pairs are blocked. 0 = off.
    #[serde(default = "default_eval_blocked_episodes")]
    pub eval_blocked_episodes: usize,
    /// TRPO settings.
    #[serde(default)]
    pub trpo: TrpoConfig,
    /// Value-baseline settings.
    #[serde(default)]
    pub value: ValueConfig,
    /// Weight initialisation of the policy and the value function.
    #[serde(default)]
    pub init: NetInit,
    /// Multi-process settings (`arcrl up`).
    #[serde(default)]
    pub pipeline: PipelineConfig,
    /// The representation server (ARC or a baseline), when `repr.enabled`.
    #[serde(default)]
    pub repr: ReprConfig,
    /// Reward shaping of the GCP with the newest φ (interleaved GCP/ARC training) or, in a
    /// downstream run, with the source's φ.
    #[serde(default)]
    pub shaping: ShapingConfig,
    /// A downstream run: the learner uses a representation (and a GCP) another run learned.
    #[serde(default)]
    pub downstream: DownstreamConfig,
    /// Hierarchical control through the source's frozen GCP (a downstream run on a `waypoints`
    /// or `room-sequence` task).
    #[serde(default)]
    pub hrl: HrlConfig,
    /// Model-based MPC instead of TRPO (the paper's reach-while-avoid comparison, §6.6).
    #[serde(default)]
    pub mpc: MpcConfig,
    /// VIME's information-gain exploration bonus added to the rewards TRPO learns from (the
    /// paper's reward-shaping comparison, §6.5).
    #[serde(default)]
    pub vime: VimeConfig,
    /// Option-critic (PPOC) instead of TRPO (the paper's hierarchical comparison, §6.7).
    #[serde(default)]
    pub ppoc: PpocConfig,
}

/// Hierarchical control (the paper's §4.3, §6.7): the learner trains a high-level policy whose
/// action commands the source's frozen GCP for `meta_step` steps ([`crate::env::commanded`]).
/// `arcrl up --phi-from` builds the commander from the source: the GCP, ψ of
/// `downstream.representation` (latent), or k-means of its latents on the source's states
/// (cluster); the high-level input is the task's state, base state + one-hot of the checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HrlConfig {
    /// `latent` (a Gaussian over latents z, goal ψ(z)), `cluster` (a categorical over k clusters,
    /// goal a member's ψ(φ(s))), `state` (a Gaussian over full goal states, HIRO-style) or `flat`
    /// (the default: no hierarchy, the policy acts on the task directly, the flat baseline).
    pub scheme: crate::env::commanded::Scheme,
    /// k of the cluster scheme (the paper sweeps 4–8); at most the number of source states.
    pub clusters: usize,
    /// Low-level steps per high-level step (the paper: 50).
    pub meta_step: usize,
    /// How the frozen GCP acts: `sampled` from π(a | s, g) (the paper) or its `mean` action.
    pub low_level: crate::env::commanded::LowLevel,
    /// How the latent and state schemes read the high-level action: `principal` (in [−1, 1]ᵈ,
    /// mapped onto the box of the source's latents or states in their principal axes), `unit`
    /// (onto their axis-aligned box, as rllab normalises actions) or `raw` (the latent or state
    /// itself, clipped to that box).
    pub action_scale: crate::env::commanded::ActionScale,
}

impl Default for HrlConfig {
    fn default() -> Self {
        Self {
            scheme: crate::env::commanded::Scheme::Flat,
            clusters: 4,
            meta_step: 50,
            low_level: crate::env::commanded::LowLevel::Sampled,
            action_scale: crate::env::commanded::ActionScale::Principal,
        }
    }
}

/// What a policy sees of each step (see [`crate::rollout::InputMap`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyInput {
    /// concat(s, g), the goal-conditioned policy.
    #[default]
    StateGoal,
    /// s alone: the raw-state baseline of a task with a fixed goal.
    State,
    /// φ(s) alone, φ frozen (the paper's §6.6: "the policy sees only φ(s)"). The actors and the
    /// learner take φ from the run's `arcrl/phi/weights` service and keep the first version they
    /// get, so both always map states with the same φ.
    Phi,
}

/// What a shaped reward measures the distance to the goal in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapingWith {
    /// ‖φ(s') − φ(g)‖ with the φ the representation server publishes.
    #[default]
    Phi,
    /// ‖CoM(s') − CoM(g)‖, the hand-specified baseline of the paper's §6.5 (x, y of the body's
    /// centre of mass; no representation server needed).
    Com,
}

/// A downstream run (`arcrl up <preset> --phi-from <source>`): the run's representation server
/// serves, without refitting, a φ that another run learned, and the learner starts from that
/// run's GCP. The source is a GCP run directory or a pretrained source (`arcrl source`), which
/// has the same layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DownstreamConfig {
    /// The source directory; empty = not a downstream run. A relative path that does not exist
    /// from the working directory is looked up from the repository root (for shipped sources).
    pub phi_from: String,
    /// Which of the source's representations to serve: the one its server fitted
    /// (`checkpoints/phi.safetensors`) or a baseline fitted on its dataset by `arcrl source`
    /// (`checkpoints/phi-<method>.safetensors`); `state` needs no file.
    pub representation: crate::repr::Method,
    /// Start the policy from the source's GCP (`checkpoints/policy.safetensors`), as the paper's
    /// shaping experiments do; false = a fresh policy.
    pub init_policy: bool,
    /// Follow a live source: the source is a GCP run that is still training (interleaved GCP/ARC),
    /// and the run's server relays each φ version the source's server publishes as it comes
    /// (checkpointed, then published), so shaping moves with it. The run starts from the source's
    /// current φ either way. Only the source's own representation can be followed, and a policy
    /// that sees φ(s) keeps the first version it got. False = the φ stays as copied.
    pub follow: bool,
}

impl Default for DownstreamConfig {
    fn default() -> Self {
        Self {
            phi_from: String::new(),
            representation: crate::repr::Method::Arc,
            init_policy: true,
            follow: false,
        }
    }
}

impl DownstreamConfig {
    /// Whether this is a downstream run.
    pub fn is_downstream(&self) -> bool {
        !self.phi_from.is_empty()
    }
}

/// Reward shaping with the representation: r = r_sparse − α ‖φ(s_{t+1}) − φ(g)‖, applied by the
/// learner to every batch once `warmup_iterations` have passed and a φ has arrived (interleaved:
/// the paper's "recursive ARC", the GCP trains on the representation learned from its own earlier
/// self; downstream: the paper's §6.5 with the source's frozen φ). α = 0 (the default) switches
/// shaping off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShapingConfig {
    /// Weight α of the latent distance.
    pub alpha: f32,
    /// Iterations trained on the sparse reward alone before shaping starts.
    pub warmup_iterations: u64,
    /// What the distance is measured in: `phi` (the served φ) or `com` (hand-specified).
    pub with: ShapingWith,
}

impl Default for ShapingConfig {
    fn default() -> Self {
        Self { alpha: 0.0, warmup_iterations: 50, with: ShapingWith::Phi }
    }
}

/// How the actor → learner pipeline of `arcrl up` runs.
///
/// Policy lag: an actor keeps acting with the newest weights it has while the learner steps, so a
/// batch may come from version v − k of the policy when the learner is at v. Batches with
/// k ≤ `max_policy_lag` are used, importance-corrected with the behaviour log-probabilities they
/// carry (`trpo.max_importance_weight`); older ones are discarded and counted. An actor produces at
/// most `batches_per_version` batches with one policy version, then waits for a newer one, so lag
/// stays small and no work is wasted on batches that would be discarded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Actor processes.
    pub actors: usize,
    /// Environments (= trajectories per batch) of each actor; 0 = ⌈trajectories_per_iteration / actors⌉,
    /// so one batch from every actor makes an iteration.
    pub envs_per_actor: usize,
    /// Largest accepted policy lag (iterations); 0 = strictly on-policy.
    pub max_policy_lag: u64,
    /// Batches an actor may produce with one policy version before it waits for a newer one.
    pub batches_per_version: usize,
    /// Write the policy snapshot `checkpoints/policy.safetensors` (what consumers load) every this
    /// many iterations and at the end; the learner's whole state is checkpointed every iteration.
    pub checkpoint_every: usize,
    /// `arcrl up` stops the run with an error when no iteration completes for this many seconds,
    /// naming who waits on what (its status line says so from 10 × the median iteration time,
    /// at least a minute); 0 = wait forever.
    pub stall_timeout_s: u64,
    /// One seed, one result: the run's metrics and φ do not depend on timing. Needs
    /// `max_policy_lag = 0` and `batches_per_version = 1`; each iteration takes exactly one batch
    /// from every actor 0..`actors` (its environments and noise drawn from the seed, the actor and
    /// the policy version), the learner never republishes a version to make up for a lost actor
    /// (it waits, and `stall_timeout_s` stops it), and the representation server refits at every
    /// `repr.refit_every_versions`-th policy version on exactly the batches of the versions before
    /// it, with no wall-clock rationing (`repr.refit_share` and `repr.refit_min_new_trajectories`
    /// unused). A learner that shapes with the run's own φ waits at version v for the refit made
    /// at the last multiple of `repr.refit_every_versions` ≤ v.
    pub deterministic: bool,
    /// iceoryx2 file prefix of the run's services; empty = made unique per run by `arcrl up`.
    pub prefix: String,
    /// Zenoh endpoint (`tcp/<ip>:<port>`, or `tls/<ip>:<port>` with the TLS files below) on
    /// which the run's bridge (`arcrl bridge`) lets other hosts join with `arcrl join <endpoint>`;
    /// empty = no bridge, this host only.
    pub listen: String,
    /// Allow [`PipelineConfig::listen`] on an address other than loopback. Off by default: a
    /// run is reachable from other machines only when asked for explicitly.
    pub listen_beyond_loopback: bool,
    /// PEM file of the hub's TLS certificate, for a `tls/` [`PipelineConfig::listen`]. Joining
    /// hosts verify it with `arcrl join --tls-root-ca <CA that signed it>`, including that it
    /// names the endpoint's address (subject alternative name).
    pub tls_certificate: String,
    /// PEM file of the private key of [`PipelineConfig::tls_certificate`].
    pub tls_private_key: String,
    /// Zenoh user/password authentication: a file of `user:password` lines. When set, the hub
    /// admits only hosts that join as one of them (`arcrl join --user U --password-file F`).
    pub auth_dictionary: String,
}

impl PipelineConfig {
    /// The socket address of [`PipelineConfig::listen`] (None when empty), refused unless it is
    /// `tcp/<ip>:<port>` or `tls/<ip>:<port>` (with both TLS files) on loopback or
    /// [`PipelineConfig::listen_beyond_loopback`] allows more.
    pub fn listen_address(&self) -> Result<Option<std::net::SocketAddr>, String> {
        let tls_files = !self.tls_certificate.is_empty() || !self.tls_private_key.is_empty();
        if self.listen.is_empty() {
            if tls_files || !self.auth_dictionary.is_empty() {
                return Err("`pipeline.tls_*` and `pipeline.auth_dictionary` secure `pipeline.listen`, \
                            which is not set"
                    .into());
            }
            return Ok(None);
        }
        let (scheme, address) = self.listen.split_once('/').unwrap_or(("", ""));
        let addr = address.parse::<std::net::SocketAddr>().ok().filter(|_| ["tcp", "tls"].contains(&scheme));
        let addr = addr.ok_or_else(|| {
            format!("`pipeline.listen` = `{}` is not `tcp/<ip>:<port>` or `tls/<ip>:<port>`", self.listen)
        })?;
        let both_files = !self.tls_certificate.is_empty() && !self.tls_private_key.is_empty();
        if scheme == "tls" && !both_files {
            return Err(format!(
                "`pipeline.listen` = `{}` needs `pipeline.tls_certificate` and `pipeline.tls_private_key`",
                self.listen
            ));
        }
        if scheme == "tcp" && tls_files {
            return Err(format!(
                "`pipeline.tls_certificate` / `tls_private_key` are set but `pipeline.listen` = `{}` is \
                 plain TCP; use `tls/<ip>:<port>`",
                self.listen
            ));
        }
        if !addr.ip().is_loopback() && !self.listen_beyond_loopback {
            return Err(format!(
                "`pipeline.listen` = `{}` is reachable from other machines; set \
                 `pipeline.listen_beyond_loopback=true` to allow it",
                self.listen
            ));
        }
        Ok(Some(addr))
    }
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            actors: 2,
            envs_per_actor: 0,
            max_policy_lag: 1,
            batches_per_version: 2,
            checkpoint_every: 10,
            stall_timeout_s: 600,
            deterministic: false,
            prefix: String::new(),
            listen: String::new(),
            listen_beyond_loopback: false,
            tls_certificate: String::new(),
            tls_private_key: String::new(),
            auth_dictionary: String::new(),
        }
    }
}

impl TrainConfig {
    /// Whether the run's representation server refits while the GCP trains (it runs, is not
    /// serve-only or relaying, and its method is fitted).
    pub fn refits_live(&self) -> bool {
        let r = &self.repr;
        r.enabled && !r.serve_only && !self.downstream.follow && r.method != crate::repr::Method::State
    }

    /// Width of the policy's input for an environment of `spec`.
    pub fn policy_input_dim(&self, spec: &crate::env::EnvSpec) -> usize {
        match self.policy_input {
            PolicyInput::StateGoal => spec.state_dim + spec.goal_dim,
            PolicyInput::State => spec.state_dim,
            PolicyInput::Phi => self.repr.output_dim(spec.state_dim),
        }
    }

    /// The policy for an environment of `spec`: categorical over its `k` options when
    /// `spec.choices == Some(k)`, else the Gaussian over its continuous actions; tanh MLP with
    /// `policy_hidden` widths on the policy input either way.
    pub fn policy(&self, spec: &crate::env::EnvSpec) -> crate::nn::Policy {
        match spec.choices {
            Some(k) => crate::nn::Policy::categorical(self.policy_input_dim(spec), k, &self.policy_hidden),
            None => {
                crate::nn::Policy::gaussian(self.policy_input_dim(spec), spec.action_dim, &self.policy_hidden)
            }
        }
    }

    /// Environments of each actor, resolving the automatic 0.
    pub fn envs_per_actor(&self) -> usize {
        match self.pipeline.envs_per_actor {
            0 => self.trajectories_per_iteration.div_ceil(self.pipeline.actors.max(1)),
            n => n,
        }
    }
}

fn default_hidden() -> Vec<usize> {
    vec![150, 100, 50]
}
fn default_gamma() -> f32 {
    0.99
}
fn default_lambda() -> f32 {
    0.97
}
fn default_eval_every() -> usize {
    10
}
fn default_eval_episodes() -> usize {
    100
}
fn default_eval_blocked_episodes() -> usize {
    100
}

/// How the policy's and the value function's weights start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetInit {
    /// Glorot-uniform, the policy's output layer scaled by 0.01 (what the GCP presets were
    /// measured with).
    #[default]
    Glorot,
    /// Orthogonal with gain √2 on hidden layers, 0.01 on the policy's output and 1 on the
    /// value's (stable-baselines3's, for the side-by-side comparison on Pendulum).
    Orthogonal,
}

/// TRPO hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrpoConfig {
    /// Trust-region size δ: the largest mean KL(π_old ‖ π_new) a step may take (the paper's
    /// "learning rate" column: 0.01 for 2-D navigation).
    pub max_kl: f32,
    /// Entropy coefficient β of the objective (the paper: 1 for navigation, 0.1 for Ant/pushing).
    pub entropy_coef: f32,
    /// Floor on each log σ of the policy (None = no floor, the paper's objective). A step's
    /// candidate is projected onto log σ ≥ floor before the line search checks it, which only
    /// lowers its KL. Keeps the GCP exploring and bounds D_act (∝ 1/σ²) as training goes on.
    /// `-inf` (e.g. `--set trpo.min_log_std=-inf`) is no floor, like leaving it unset.
    pub min_log_std: Option<f32>,
    /// Conjugate-gradient iterations.
    pub cg_iters: usize,
    /// Damping added to the Fisher-vector product, F + λI, for a well-conditioned CG.
    pub cg_damping: f32,
    /// Line-search shrink factor per backtrack.
    pub backtrack_coef: f32,
    /// Line-search attempts before giving up (and restoring θ_old).
    pub backtrack_iters: usize,
    /// Truncation ρ̄ of the importance weights π_old/π_behaviour applied to samples of an older
    /// policy (policy lag): bounds their variance at the price of a small bias, as in V-trace.
    pub max_importance_weight: f32,
}

impl Default for TrpoConfig {
    fn default() -> Self {
        Self {
            max_kl: 0.01,
            entropy_coef: 0.0,
            min_log_std: None,
            cg_iters: 10,
            cg_damping: 0.1,
            backtrack_coef: 0.8,
            backtrack_iters: 10,
            max_importance_weight: 2.0,
        }
    }
}

/// Value-function hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValueConfig {
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub lr: f32,
    /// Passes over the batch per iteration.
    pub epochs: usize,
    /// Samples per Adam step.
    pub minibatch: usize,
    /// Fit V on returns standardised by the mean and sd of each iteration's targets (outputs
    /// rescaled so predictions are kept, as PopArt does) and predict in reward units. Makes the
    /// baseline indifferent to the reward's scale, which the shaping weight α changes 256-fold;
    /// the paper's rllab linear baseline, fitted by least squares, is indifferent to it too.
    /// Off (false) keeps the plain regression the GCP presets were measured with.
    pub normalise_targets: bool,
}

impl Default for ValueConfig {
    fn default() -> Self {
        Self { hidden: vec![64, 64], lr: 1e-3, epochs: 5, minibatch: 256, normalise_targets: false }
    }
}
