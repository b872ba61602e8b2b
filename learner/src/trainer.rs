//! The in-process trainer: environments stepped in the learner itself, no other process.
//!
//! It is the reference the multi-process pipeline is compared with, and the quickest way to try a
//! preset (`arcrl train <preset>`). One iteration: roll out `trajectories_per_iteration` whole
//! episodes in lockstep into one rollout buffer (the same layout and code an actor uses), then
//! [`Learner::update`] on it, then an optional evaluation.

use crate::update::{Evaluation, Evaluator, Learner, UpdateReport};
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::{make_env, EnvBatch};
use arcrl_shared::metrics::MetricsWriter;
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::{collect, CollectWork, RolloutLayout, RolloutView};
use arcrl_shared::run_dir::RunDir;
use std::path::Path;
use std::time::Instant;

/// One iteration's summary.
#[derive(Debug, Clone)]
pub struct IterationReport {
    /// The update.
    pub update: UpdateReport,
    /// Deterministic-policy evaluation, when run this iteration.
    pub eval: Option<Evaluation>,
}

/// Whether iteration `it` (1-based) of `total` is an evaluation iteration.
pub fn is_eval_iteration(cfg: &TrainConfig, it: u64) -> bool {
    cfg.eval_every > 0 && (it.is_multiple_of(cfg.eval_every as u64) || it == cfg.iterations as u64)
}

/// Learner, environments and rollout buffer of an in-process run.
pub struct Trainer {
    /// Policy, value function and TRPO.
    pub learner: Learner,
    envs: EnvBatch,
    rng: Rng,
    work: CollectWork,
    buf: Vec<f32>,
    evaluator: Evaluator,
}

impl Trainer {
    /// Builds everything from a validated config.
    pub fn new(cfg: TrainConfig) -> anyhow::Result<Self> {
        let n = cfg.trajectories_per_iteration;
        let envs = EnvBatch::new(n, cfg.seed, || make_env(&cfg.env, &cfg.env_config))?;
        let evaluator = Evaluator::new(&cfg, cfg.eval_episodes)?;
        let rng = Rng::stream(cfg.seed, u64::MAX - 1);
        Ok(Self {
            learner: Learner::new(cfg)?,
            envs,
            rng,
            work: CollectWork::default(),
            buf: vec![],
            evaluator,
        })
    }

    /// Mean return and success rates of the deterministic policy.
    pub fn evaluate(&mut self) -> anyhow::Result<Evaluation> {
        let l = &self.learner;
        self.evaluator.evaluate(&l.policy, &l.params, input_map(l)?)
    }

    /// One full iteration: rollouts, update, optional evaluation.
    pub fn iterate(&mut self) -> anyhow::Result<IterationReport> {
        let layout = RolloutLayout::for_spec(self.envs.spec(), self.envs.len());
        self.buf.resize(layout.len(), 0.0);
        let l = &self.learner;
        let map = input_map(l)?;
        collect(
            &mut self.envs,
            &l.policy,
            &l.params,
            map,
            false,
            &mut self.rng,
            &mut self.work,
            &mut self.buf,
        )?;
        let view = RolloutView::new(layout, self.learner.version, &self.buf).map_err(anyhow::Error::msg)?;
        let update = self.learner.update(&[view]);
        let eval = if is_eval_iteration(&self.learner.cfg, update.iteration) {
            Some(self.evaluate()?)
        } else {
            None
        };
        Ok(IterationReport { update, eval })
    }

    /// Runs every iteration, writing `metrics.jsonl` (and the resolved config and final policy)
    /// into `run_dir`; `progress` is called after each iteration.
    pub fn run(&mut self, run_dir: &Path, mut progress: impl FnMut(&IterationReport)) -> anyhow::Result<()> {
        let dir = RunDir::new(run_dir);
        std::fs::create_dir_all(dir.checkpoints())?;
        std::fs::write(dir.config(), toml::to_string(&self.learner.cfg)?)?;
        let mut metrics = MetricsWriter::open(run_dir, "learner")?;
        let start = Instant::now();
        while self.learner.version < self.learner.cfg.iterations as u64 {
            let t = Instant::now();
            let rep = self.iterate()?;
            let mut f = rep.update.fields();
            f.insert("iteration_ms".into(), (t.elapsed().as_secs_f64() * 1e3).into());
            f.insert("elapsed_s".into(), start.elapsed().as_secs_f64().into());
            insert_eval(&mut f, rep.eval);
            metrics.write("iteration", rep.update.iteration, f)?;
            progress(&rep);
        }
        let l = &self.learner;
        arcrl_shared::nn::checkpoint::save_policy(&dir.policy(), &l.policy, &l.params, l.version)?;
        Ok(())
    }
}

/// The learner's input map, or why an in-process run has none: its φ comes from a server.
fn input_map(l: &Learner) -> anyhow::Result<arcrl_shared::rollout::InputMap<'_>> {
    l.input_map().ok_or_else(|| {
        anyhow::anyhow!(
            "`policy_input = \"phi\"` needs the φ a representation server serves: run it with \
             `arcrl up <preset> --phi-from <source>`, not in one process"
        )
    })
}

/// Adds `eval_return_mean`, `eval_success_rate`, `eval_blocked_success_rate`,
/// `eval_final_distance`, `eval_clean_success_rate` and `eval_sampled_success_rate` to a metrics
/// record.
pub fn insert_eval(f: &mut serde_json::Map<String, serde_json::Value>, eval: Option<Evaluation>) {
    if let Some(e) = eval {
        f.insert("eval_return_mean".into(), e.return_mean.into());
        if let Some(s) = e.success_rate {
            f.insert("eval_success_rate".into(), s.into());
        }
        if let Some(s) = e.blocked_success_rate {
            f.insert("eval_blocked_success_rate".into(), s.into());
        }
        if let Some(d) = e.final_distance {
            f.insert("eval_final_distance".into(), d.into());
        }
        if let Some(c) = e.clean_success_rate {
            f.insert("eval_clean_success_rate".into(), c.into());
        }
        if let Some(s) = e.sampled_success_rate {
            f.insert("eval_sampled_success_rate".into(), s.into());
        }
    }
}
