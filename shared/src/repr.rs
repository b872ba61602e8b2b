//! The representation φ every process agrees on: which method learns it, its network shape, and
//! how the representation server refits and serves it. Consumers rebuild the encoder network from
//! this config ([`phi_network`]) and take its parameters from the `arcrl/phi/weights` service.

use crate::check::{each, refuse};
use crate::nn::{Activation, Mlp};
use serde::{Deserialize, Serialize};

/// How φ is learned (the paper's ARC and the baselines of its appendix, on the same data).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Actionable representation: ‖φ(s_i) − φ(s_j)‖ regressed onto D_act(s_i, s_j).
    #[default]
    Arc,
    /// β-VAE on single states; φ is the encoder mean.
    Vae,
    /// Slowness: consecutive states close in φ, random pairs kept apart (hinge).
    Slowness,
    /// Predictive model: latent forward model plus reconstruction of the state from φ.
    Predictive,
    /// Inverse model: a_t predicted from (φ(s_t), φ(s_{t+1})) plus a β-weighted forward term.
    Inverse,
    /// The raw state (identity); the reference every other method is compared with.
    State,
}

impl Method {
    /// Its name in configs and file names.
    pub fn name(self) -> &'static str {
        match self {
            Method::Arc => "arc",
            Method::Vae => "vae",
            Method::Slowness => "slowness",
            Method::Predictive => "predictive",
            Method::Inverse => "inverse",
            Method::State => "state",
        }
    }

    /// Every method, ARC first.
    pub const ALL: [Method; 6] =
        [Method::Arc, Method::Vae, Method::Slowness, Method::Predictive, Method::Inverse, Method::State];

    /// Parses a config name.
    pub fn parse(name: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|m| m.name() == name).ok_or_else(|| {
            let names: Vec<&str> = Self::ALL.iter().map(|m| m.name()).collect();
            format!("unknown representation method `{name}` (one of {})", names.join(", "))
        })
    }
}

/// The slowness baseline's objective (`repr.slowness_objective`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SlownessObjective {
    /// The appendix's: the VAE objective on s_t (β = `vae_beta`) plus α‖μ(s_{t+1}) − μ(s_t)‖
    /// (α = `slowness_alpha`).
    #[default]
    Paper,
    /// ‖φ(s_t) − φ(s_{t+1})‖² plus a hinge max(0, m − ‖φ(s_a) − φ(s_b)‖)² on random pairs
    /// (m = `slowness_margin`): slowness as a contrastive metric-learning objective.
    Hinge,
}

/// The predictive baseline's objective (`repr.predictive_objective`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PredictiveObjective {
    /// The appendix's: decode the predicted next latent into the next state,
    /// ‖ŝ_{t+1} − ψ(f(φ(s_t), a_t))‖².
    #[default]
    Paper,
    /// A latent forward model with a reconstruction, ‖ψ(φ(s_t)) − ŝ_t‖² + ‖f(φ(s_t), a_t) − φ(s_{t+1})‖².
    Latent,
}

/// What ARC regresses ‖φ(s_i) − φ(s_j)‖ onto (`repr.dact_target`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum DactTarget {
    /// D_act itself: the paper's objective. With a state-independent Σ, D_act is a *squared*
    /// Euclidean distance between action profiles, so it breaks the triangle inequality and no
    /// Euclidean latent fits it exactly.
    #[default]
    Dact,
    /// √D_act: the Euclidean distance between action profiles, a true metric a Euclidean latent
    /// can fit.
    Sqrt,
}

impl DactTarget {
    /// The target of one D_act value.
    pub fn apply(self, d: f32) -> f32 {
        match self {
            DactTarget::Dact => d,
            // D_act ≥ 0 up to rounding; a tiny negative value must not become NaN.
            DactTarget::Sqrt => d.max(0.0).sqrt(),
        }
    }
}

/// How ARC's targets are scaled per refit (`repr.dact_normalise`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum DactNormalise {
    /// Targets as they are (the paper). Their scale follows the policy: D_act ∝ 1/σ².
    #[default]
    None,
    /// Targets divided by their mean over the refit's training matrix (off-diagonal), so φ's
    /// scale stays put as σ shrinks; held-out targets use the same divisor.
    Mean,
}

/// The `[repr]` table of a run config. Defaults are the paper's (appendix: 500 trajectories of
/// fresh data, ReLU networks with linear outputs, Adam 1e-3) where it states them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReprConfig {
    /// Start the representation server with the run (`arcrl up`).
    pub enabled: bool,
    /// Serve the φ in the run's `checkpoints/phi.safetensors` and never refit it: a downstream
    /// run's server (set by `arcrl up --phi-from`).
    pub serve_only: bool,
    /// Which objective learns φ.
    pub method: Method,
    /// Latent dimension (2 for the 2-D maps of the paper's figure 4).
    pub latent_dim: usize,
    /// Hidden widths of φ (ReLU; linear output).
    pub hidden: Vec<usize>,
    /// Adam learning rate (the paper: 1e-3).
    pub lr: f32,
    /// Trajectories kept in the sliding dataset (the paper: 500 × 100 steps).
    pub dataset_trajectories: usize,
    /// Fraction of arriving trajectories held out for the validation loss (every 5th: 0.2).
    pub holdout: f32,
    /// Goal states s_i, s_j of the D_act matrix per refit (N).
    pub dact_goals: usize,
    /// Intermediate states s the D_act expectation averages over (M).
    pub dact_states: usize,
    /// States the held-out D_act matrix of the validation numbers averages over; 0 = `dact_states`.
    /// Those numbers are only as exact as this Monte Carlo estimate: with 128 states, two
    /// estimates rank the same held-out pairs differently enough to move ρ by a few hundredths
    /// (`docs/results/nav2d-settings.md`).
    pub dact_val_states: usize,
    /// ARC: ‖φ_i − φ_j‖ is fitted to D_act (`"dact"`, the paper) or to √D_act (`"sqrt"`).
    pub dact_target: DactTarget,
    /// ARC: `"none"` (the paper) or `"mean"`: targets divided by their training-matrix mean.
    pub dact_normalise: DactNormalise,
    /// Adam steps per refit (with `refit_max_steps`, the chunk between convergence checks).
    pub steps_per_refit: usize,
    /// ARC: 0 = off (exactly `steps_per_refit` steps). Otherwise chunks of `steps_per_refit`
    /// steps continue while a chunk improves the held-out loss (the train loss without held-out
    /// data) by at least 1 %, up to this many steps in all.
    pub refit_max_steps: usize,
    /// ARC with `refit_max_steps`: chunks in a row that may fall short of the 1 % gain before the
    /// refit stops (1: the first one stops it). 2 measured within the seeds' spread of 1 on the
    /// nav2d presets (`docs/results/nav2d-settings.md`).
    pub refit_patience: usize,
    /// Pairs (ARC) or samples (baselines) per Adam step.
    pub pairs_per_step: usize,
    /// ARC: states each Adam step draws from the refit's `dact_goals`, its pairs taken among
    /// them; 0 (or ≥ `dact_goals`) = all of them. A step costs φ's forward and backward pass on
    /// these rows, so fewer make a refit cheaper at the same pairs per step.
    pub states_per_step: usize,
    /// Refit after this many new policy versions …
    pub refit_every_versions: u64,
    /// … or after this many new training trajectories, whichever comes first.
    pub refit_min_new_trajectories: usize,
    /// Scheduling niceness (0–19) of the refit thread and its rayon pool: 0 shares the cores
    /// equally with the actors and the learner; 19 lets a refit take only what they leave idle.
    /// Request serving keeps normal priority either way.
    pub refit_nice: i32,
    /// Largest fraction of the wall clock the refit worker may be busy, in (0, 1]: after a refit
    /// of t seconds the next one waits until t · (1 − share) / share more have passed (the final
    /// refit never waits). 1 refits back to back whenever one is due. On a machine whose cores the
    /// actors and the learner already fill, a refit takes its cores from them: a share of 0.1
    /// bounds ARC's cost to about a tenth of the GCP's speed (`docs/benchmarks.md`).
    pub refit_share: f32,
    /// Largest batch one φ(s) request may carry; larger requests get a `TooLarge` error.
    pub max_request_states: usize,
    /// VAE: weight β of the KL term.
    pub vae_beta: f32,
    /// Inverse model: weight β of the forward-model term.
    pub inverse_forward_beta: f32,
    /// Slowness: the appendix's VAE-based objective or a contrastive hinge.
    pub slowness_objective: SlownessObjective,
    /// Slowness (`paper`): weight α of ‖μ(s_{t+1}) − μ(s_t)‖; its β is `vae_beta`.
    pub slowness_alpha: f32,
    /// Slowness (`hinge`): margin of the hinge that keeps random pairs apart.
    pub slowness_margin: f32,
    /// Predictive: the appendix's decoded next state or a latent forward model.
    pub predictive_objective: PredictiveObjective,
    /// Adam steps of the decoder ψ (latent → state) fitted after each refit, warm-started from the
    /// previous ψ, on the refit's dataset (appendix A.5); served on `arcrl/psi`. 0 = no ψ.
    pub psi_steps: usize,
}

impl Default for ReprConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            serve_only: false,
            method: Method::Arc,
            latent_dim: 2,
            hidden: vec![128, 128],
            lr: 1e-3,
            dataset_trajectories: 500,
            holdout: 0.2,
            dact_goals: 256,
            dact_states: 128,
            dact_val_states: 0,
            dact_target: DactTarget::Dact,
            dact_normalise: DactNormalise::None,
            steps_per_refit: 500,
            refit_max_steps: 0,
            refit_patience: 1,
            pairs_per_step: 1024,
            states_per_step: 0,
            refit_every_versions: 10,
            refit_min_new_trajectories: 500,
            refit_nice: 0,
            refit_share: 1.0,
            max_request_states: 65_536,
            vae_beta: 1.0,
            inverse_forward_beta: 1.0,
            slowness_objective: SlownessObjective::Paper,
            slowness_alpha: 1.0,
            slowness_margin: 1.0,
            predictive_objective: PredictiveObjective::Paper,
            psi_steps: 500,
        }
    }
}

impl ReprConfig {
    /// The latent dimension φ really has: the state dimension for [`Method::State`].
    pub fn output_dim(&self, state_dim: usize) -> usize {
        if self.method == Method::State {
            state_dim
        } else {
            self.latent_dim
        }
    }

    /// Checks values that parse but cannot work; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.latent_dim == 0 {
            return refuse("repr.latent_dim", "must be at least 1");
        }
        if self.hidden.contains(&0) {
            return refuse("repr.hidden", "layer widths must be ≥ 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return refuse("repr.lr", "must be a finite number > 0");
        }
        if self.dataset_trajectories < 5 {
            return refuse("repr.dataset_trajectories", "must be at least 5");
        }
        if !(self.holdout > 0.0 && self.holdout < 0.5) {
            return refuse("repr.holdout", "must be in (0, 0.5)");
        }
        if self.dact_goals < 2 || self.dact_states == 0 {
            return refuse("repr.dact_goals/dact_states", "need at least 2 goals and 1 state");
        }
        if self.steps_per_refit == 0 || self.pairs_per_step == 0 {
            return refuse("repr.steps_per_refit/pairs_per_step", "must be at least 1");
        }
        if self.states_per_step == 1 {
            return refuse("repr.states_per_step", "must be 0 (all) or at least 2: a pair needs two states");
        }
        if self.refit_max_steps != 0 && self.refit_max_steps < self.steps_per_refit {
            return refuse("repr.refit_max_steps", "must be 0 (off) or at least `repr.steps_per_refit`");
        }
        if self.refit_patience == 0 {
            return refuse(
                "repr.refit_patience",
                "must be at least 1 (the first chunk without gain stops the refit)",
            );
        }
        if !(0..=19).contains(&self.refit_nice) {
            return refuse("repr.refit_nice", "must be a niceness in 0..=19");
        }
        if !(self.refit_share > 0.0 && self.refit_share <= 1.0) {
            return refuse("repr.refit_share", "must be a fraction in (0, 1]");
        }
        if self.refit_every_versions == 0 {
            return refuse("repr.refit_every_versions", "must be at least 1");
        }
        if self.max_request_states == 0 || self.max_request_states > 1 << 24 {
            return refuse("repr.max_request_states", "must be between 1 and 16777216");
        }
        let weights = [
            ("repr.vae_beta", self.vae_beta),
            ("repr.inverse_forward_beta", self.inverse_forward_beta),
            ("repr.slowness_margin", self.slowness_margin),
        ];
        each(&weights, |v| v.is_finite() && v >= 0.0, "must be a finite number ≥ 0")
    }

    /// Every held-out trajectory index: of each `round(1 / holdout)` arrivals, the last.
    pub fn is_held_out(&self, arrival: u64) -> bool {
        let every = (1.0 / self.holdout).round().max(2.0) as u64;
        arrival % every == every - 1
    }
}

/// The encoder network φ: state → latent, ReLU hidden layers, linear output. [`Method::State`]
/// is a single linear layer initialised to the identity (so every method has one interface).
pub fn phi_network(state_dim: usize, cfg: &ReprConfig) -> Mlp {
    if cfg.method == Method::State {
        return Mlp::new(&[state_dim, state_dim], Activation::Relu);
    }
    let mut sizes = vec![state_dim];
    sizes.extend_from_slice(&cfg.hidden);
    sizes.push(cfg.latent_dim);
    Mlp::new(&sizes, Activation::Relu)
}

/// The decoder ψ: latent → state of a φ of `cfg` (appendix A.5): a ReLU MLP with φ's hidden
/// widths in reverse and a linear output; the identity's shape for [`Method::State`], whose ψ is
/// the identity ([`identity_params`]).
pub fn psi_network(state_dim: usize, cfg: &ReprConfig) -> Mlp {
    if cfg.method == Method::State {
        return Mlp::new(&[state_dim, state_dim], Activation::Relu);
    }
    let mut sizes = vec![cfg.latent_dim];
    sizes.extend(cfg.hidden.iter().rev());
    sizes.push(state_dim);
    Mlp::new(&sizes, Activation::Relu)
}

/// The identity parameters of [`phi_network`] for [`Method::State`].
pub fn identity_params(state_dim: usize) -> Vec<f32> {
    let mut p = vec![0.0; state_dim * state_dim + state_dim];
    for i in 0..state_dim {
        p[i * state_dim + i] = 1.0;
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_keys_parse_default_to_the_paper_and_are_checked() {
        let d = ReprConfig::default();
        assert_eq!(
            (d.dact_target, d.dact_normalise, d.refit_max_steps),
            (DactTarget::Dact, DactNormalise::None, 0)
        );
        let c: ReprConfig =
            toml::from_str("dact_target = \"sqrt\"\ndact_normalise = \"mean\"\nrefit_max_steps = 2000")
                .unwrap();
        assert_eq!(
            (c.dact_target, c.dact_normalise, c.refit_max_steps),
            (DactTarget::Sqrt, DactNormalise::Mean, 2000)
        );
        assert!(c.validate().is_ok());
        assert!(toml::from_str::<ReprConfig>("dact_target = \"log\"").is_err());
        let short = ReprConfig { refit_max_steps: 100, ..ReprConfig::default() };
        assert!(short.validate().unwrap_err().contains("refit_max_steps"));
        let impatient = ReprConfig { refit_patience: 0, ..ReprConfig::default() };
        assert!(impatient.validate().unwrap_err().contains("refit_patience"));
    }

    #[test]
    fn sqrt_target_never_makes_nan() {
        assert_eq!(DactTarget::Sqrt.apply(4.0), 2.0);
        assert_eq!(DactTarget::Sqrt.apply(-1e-7), 0.0);
        assert_eq!(DactTarget::Dact.apply(4.0), 4.0);
    }
}
