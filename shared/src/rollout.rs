//! The rollout batch: one flat `[f32]` in contiguous sections, the payload of a rollout message.
//!
//! Layout for `n` trajectories of `T` steps (time-major inside each section, so the rows a policy
//! forward needs at step `t` are contiguous and environments write their next states in place):
//!
//! | section | shape | meaning |
//! |---|---|---|
//! | `states` | (T+1) × n × state_dim | s_0 … s_T (s_T bootstraps the time limit) |
//! | `goals` | n × goal_dim | one goal per trajectory |
//! | `actions` | T × n × act_dim | sampled actions, before the environment clips them |
//! | `log_prob` | T × n | log π_behaviour(a_t \| s_t, g): the importance correction needs nothing else |
//! | `rewards` | T × n | r_t |
//! | `success` | T × n | 1.0 where the goal test held after step t |
//!
//! [`collect`] writes a batch straight into such a buffer (a loaned shared-memory sample or a
//! `Vec`), and [`PolicyInputs`] reads concat(s_t, g) rows from any number of batches in place.
//! A policy that sees something else of a step (s alone, or φ(s) of a frozen encoder: the
//! downstream policies of the paper's §6.6) names it with an [`InputMap`].

use crate::config::PolicyInput;
use crate::env::{EnvBatch, EnvError, EnvSpec};
use crate::nn::{Dense, InferScratch, Mlp, MlpWork, Policy, Rows};
use crate::rng::Rng;

/// Shape of one rollout batch; everything else (section offsets, length) follows from it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RolloutLayout {
    /// Trajectories (one per environment of the actor).
    pub n_traj: usize,
    /// Steps per trajectory (the horizon).
    pub n_steps: usize,
    /// State dimension.
    pub state_dim: usize,
    /// Goal dimension (0 for tasks without goals).
    pub goal_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
}

/// Offsets of each section in the flat buffer.
#[derive(Debug, Clone, Copy)]
struct Offsets {
    goals: usize,
    actions: usize,
    log_prob: usize,
    rewards: usize,
    success: usize,
    end: usize,
}

impl RolloutLayout {
    /// The layout of `n_traj` full-horizon episodes of the environment `spec` describes.
    pub fn for_spec(spec: &EnvSpec, n_traj: usize) -> Self {
        Self {
            n_traj,
            n_steps: spec.horizon,
            state_dim: spec.state_dim,
            goal_dim: spec.goal_dim,
            act_dim: spec.action_dim,
        }
    }

    fn offsets(&self) -> Offsets {
        let (n, t) = (self.n_traj, self.n_steps);
        let goals = (t + 1) * n * self.state_dim;
        let actions = goals + n * self.goal_dim;
        let log_prob = actions + t * n * self.act_dim;
        let rewards = log_prob + t * n;
        let success = rewards + t * n;
        Offsets { goals, actions, log_prob, rewards, success, end: success + t * n }
    }

    /// Floats in the flat buffer.
    pub fn len(&self) -> usize {
        self.offsets().end
    }

    /// Whether the layout holds no data.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Environment steps in the batch.
    pub fn steps(&self) -> usize {
        self.n_traj * self.n_steps
    }

    /// Policy input width, state + goal.
    pub fn input_dim(&self) -> usize {
        self.state_dim + self.goal_dim
    }
}

/// A rollout batch read in place.
#[derive(Clone, Copy)]
pub struct RolloutView<'a> {
    /// Its shape.
    pub layout: RolloutLayout,
    /// Version of the policy that produced it.
    pub policy_version: u64,
    data: &'a [f32],
}

impl<'a> RolloutView<'a> {
    /// Views `data` with `layout`; fails if the lengths disagree.
    pub fn new(layout: RolloutLayout, policy_version: u64, data: &'a [f32]) -> Result<Self, String> {
        if data.len() != layout.len() {
            return Err(format!(
                "rollout payload has {} floats, its header implies {}",
                data.len(),
                layout.len()
            ));
        }
        Ok(Self { layout, policy_version, data })
    }

    /// The whole payload.
    pub fn data(&self) -> &'a [f32] {
        self.data
    }

    /// States s_t of every trajectory at step `t` (0..=T), `n × state_dim`.
    pub fn states_at(&self, t: usize) -> &'a [f32] {
        let w = self.layout.n_traj * self.layout.state_dim;
        &self.data[t * w..(t + 1) * w]
    }

    /// All states s_0..s_T, `(T+1) × n × state_dim`.
    pub fn states(&self) -> &'a [f32] {
        &self.data[..self.layout.offsets().goals]
    }

    /// Goals, `n × goal_dim`.
    pub fn goals(&self) -> &'a [f32] {
        let o = self.layout.offsets();
        &self.data[o.goals..o.actions]
    }

    /// Actions, `T × n × act_dim`.
    pub fn actions(&self) -> &'a [f32] {
        let o = self.layout.offsets();
        &self.data[o.actions..o.log_prob]
    }

    /// Behaviour log-probabilities, `T × n`.
    pub fn log_prob(&self) -> &'a [f32] {
        let o = self.layout.offsets();
        &self.data[o.log_prob..o.rewards]
    }

    /// Rewards, `T × n`.
    pub fn rewards(&self) -> &'a [f32] {
        let o = self.layout.offsets();
        &self.data[o.rewards..o.success]
    }

    /// Success flags, `T × n`.
    pub fn success(&self) -> &'a [f32] {
        let o = self.layout.offsets();
        &self.data[o.success..o.end]
    }

    /// Whether trajectory `i` reached its goal at any step.
    pub fn reached(&self, i: usize) -> bool {
        let n = self.layout.n_traj;
        self.success().iter().skip(i).step_by(n).any(|&s| s > 0.5)
    }

    /// FNV-1a hash of the payload bytes: lets two processes show they saw the same bytes.
    pub fn checksum(&self) -> u64 {
        checksum(self.data)
    }
}

/// FNV-1a over the bytes of `data`.
pub fn checksum(data: &[f32]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for v in data {
        for b in v.to_bits().to_le_bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// What a policy sees of each step, made from the rollout's states and goals (the rollout
/// itself always carries the raw states, which the representation server and shaping read).
#[derive(Clone, Copy)]
pub enum InputMap<'a> {
    /// concat(s, g): the goal-conditioned policy's input.
    StateGoal,
    /// s alone (a task whose goal is fixed, learned from the raw state).
    State,
    /// φ(s) of a frozen encoder, and nothing else: no gradient reaches φ.
    Phi {
        /// The encoder.
        net: &'a Mlp,
        /// Its parameters.
        params: &'a [f32],
    },
}

impl<'a> InputMap<'a> {
    /// The map a run's `policy_input` names, given its φ when it has one; None for `phi`
    /// before the φ arrived.
    pub fn of(input: PolicyInput, phi: Option<(&'a Mlp, &'a [f32])>) -> Option<Self> {
        match input {
            PolicyInput::StateGoal => Some(InputMap::StateGoal),
            PolicyInput::State => Some(InputMap::State),
            PolicyInput::Phi => phi.map(|(net, params)| InputMap::Phi { net, params }),
        }
    }

    /// Floats per input row for states of `state_dim` and goals of `goal_dim`.
    pub fn width(&self, state_dim: usize, goal_dim: usize) -> usize {
        match self {
            InputMap::StateGoal => state_dim + goal_dim,
            InputMap::State => state_dim,
            InputMap::Phi { net, .. } => net.output_dim(),
        }
    }
}

/// The inputs of whole batches under an [`InputMap`], made once per iteration: φ(s) of every
/// state of every batch (a frozen φ is evaluated once, not once per pass of TRPO and the value
/// fit), or nothing to make for the maps that read the batches in place.
pub enum MappedInputs {
    /// concat(s, g) read in place.
    StateGoal,
    /// s read in place.
    State,
    /// φ(s_0 … s_T) of each batch, in the batch's time-major order.
    Features {
        /// One buffer per batch, `(T+1) × n × width`.
        per_batch: Vec<Vec<f32>>,
        /// φ's output width.
        width: usize,
    },
}

impl MappedInputs {
    /// The inputs of `views` under `map`.
    pub fn of(map: InputMap, views: &[RolloutView]) -> Self {
        match map {
            InputMap::StateGoal => MappedInputs::StateGoal,
            InputMap::State => MappedInputs::State,
            InputMap::Phi { net, params } => {
                let mut work = MlpWork::default();
                let width = net.output_dim();
                let per_batch = views
                    .iter()
                    .map(|v| {
                        let (states, rows) = (v.states(), (v.layout.n_steps + 1) * v.layout.n_traj);
                        let mut z = vec![0.0; rows * width];
                        net.forward(params, states, rows, &mut work, &mut z);
                        z
                    })
                    .collect();
                MappedInputs::Features { per_batch, width }
            }
        }
    }
}

/// Reusable buffers of [`collect`].
#[derive(Default)]
pub struct CollectWork {
    work: MlpWork,
    /// The policy's outputs at the current step: means (Gaussian) or logits (categorical).
    outputs: Vec<f32>,
    features: Vec<f32>,
    scratch: InferScratch,
}

/// concat(s, g) rows of one step: `states` is `n × sd`, `goals` is `n × gd`.
struct StepInputs<'a> {
    states: &'a [f32],
    goals: &'a [f32],
    sd: usize,
    gd: usize,
}

impl Rows for StepInputs<'_> {
    fn width(&self) -> usize {
        self.sd + self.gd
    }
    fn len(&self) -> usize {
        self.states.len() / self.sd
    }
    fn copy_rows(&self, start: usize, out: &mut [f32]) {
        let (sd, gd) = (self.sd, self.gd);
        for (k, row) in out.chunks_exact_mut(sd + gd).enumerate() {
            let i = start + k;
            row[..sd].copy_from_slice(&self.states[i * sd..(i + 1) * sd]);
            row[sd..].copy_from_slice(&self.goals[i * gd..(i + 1) * gd]);
        }
    }
}

/// Rolls out one episode in every environment of `envs` with the policy at `params`, which sees
/// each step through `inputs`, writing the batch straight into `out` (length
/// [`RolloutLayout::len`] for `envs.len()` trajectories of the horizon). `deterministic` takes the
/// policy's mode (evaluation: the Gaussian mean, the most probable option); `rng` draws the
/// actions otherwise.
#[allow(clippy::too_many_arguments)]
pub fn collect(
    envs: &mut EnvBatch,
    policy: &Policy,
    params: &[f32],
    inputs: InputMap,
    deterministic: bool,
    rng: &mut Rng,
    work: &mut CollectWork,
    out: &mut [f32],
) -> Result<RolloutLayout, EnvError> {
    let layout = RolloutLayout::for_spec(envs.spec(), envs.len());
    assert_eq!(out.len(), layout.len(), "rollout buffer length");
    let (n, sd, gd, ad) = (layout.n_traj, layout.state_dim, layout.goal_dim, layout.act_dim);
    assert_eq!(inputs.width(sd, gd), policy.input_dim(), "the policy's input width and its input map");
    assert_eq!(policy.act_dim, ad, "the policy's action width and the environment's");
    assert_eq!(
        policy.classes(),
        envs.spec().choices,
        "a categorical policy's options and the environment's choices (a Gaussian acts where there are none)"
    );
    let od = policy.output_dim();
    let o = layout.offsets();
    let (states, rest) = out.split_at_mut(o.goals);
    let (goals, rest) = rest.split_at_mut(o.actions - o.goals);
    let (actions, rest) = rest.split_at_mut(o.log_prob - o.actions);
    let (log_probs, rest) = rest.split_at_mut(o.rewards - o.log_prob);
    let (rewards, success) = rest.split_at_mut(o.success - o.rewards);
    envs.reset_all(&mut states[..n * sd], goals);
    work.outputs.resize(n * od, 0.0);
    for t in 0..layout.n_steps {
        let (now, next) = states[t * n * sd..(t + 2) * n * sd].split_at_mut(n * sd);
        let CollectWork { work: mlp_work, outputs, features, scratch } = &mut *work;
        match inputs {
            InputMap::StateGoal => {
                policy.forward_rows(params, &StepInputs { states: now, goals, sd, gd }, mlp_work, outputs)
            }
            InputMap::State => policy.forward_rows(
                params,
                &StepInputs { states: now, goals: &[], sd, gd: 0 },
                mlp_work,
                outputs,
            ),
            InputMap::Phi { net, params: phi } => {
                let k = net.output_dim();
                features.resize(n * k, 0.0);
                net.infer(phi, now, features, scratch);
                policy.forward_rows(params, &Dense::new(features, k), mlp_work, outputs);
            }
        }
        let a_t = &mut actions[t * n * ad..(t + 1) * n * ad];
        if deterministic {
            policy.mode(&work.outputs, a_t);
        } else {
            policy.sample(params, &work.outputs, rng, a_t);
        }
        for (i, lp) in log_probs[t * n..(t + 1) * n].iter_mut().enumerate() {
            *lp = policy.log_prob(params, &a_t[i * ad..(i + 1) * ad], &work.outputs[i * od..(i + 1) * od]);
        }
        envs.step_all(a_t, goals, next, &mut rewards[t * n..(t + 1) * n], &mut success[t * n..(t + 1) * n])?;
    }
    Ok(layout)
}

/// Policy input rows for steps `t0..t1` of several batches, in order: batch, then step, then
/// trajectory: concat(s_t, g) read in place, or what an [`InputMap`] made of them. The TRPO
/// step, the value fit and φ read their inputs through this.
pub struct PolicyInputs<'a> {
    views: &'a [RolloutView<'a>],
    mapped: &'a MappedInputs,
    t0: usize,
    /// First row of each view, plus the total at the end.
    starts: Vec<usize>,
    width: usize,
}

impl<'a> PolicyInputs<'a> {
    /// concat(s_t, g) rows of steps `t0..t1` (each in `0..=T`) of every view; all views must share
    /// state and goal dims.
    pub fn new(views: &'a [RolloutView<'a>], t0: usize, t1: usize) -> Self {
        Self::mapped(views, &MappedInputs::StateGoal, t0, t1)
    }

    /// [`PolicyInputs::new`] with the rows `mapped` makes (from these `views`).
    pub fn mapped(views: &'a [RolloutView<'a>], mapped: &'a MappedInputs, t0: usize, t1: usize) -> Self {
        let width_of = |l: &RolloutLayout| match mapped {
            MappedInputs::StateGoal => l.input_dim(),
            MappedInputs::State => l.state_dim,
            MappedInputs::Features { width, .. } => *width,
        };
        if let MappedInputs::Features { per_batch, .. } = mapped {
            assert_eq!(per_batch.len(), views.len(), "mapped inputs of other batches");
        }
        let width = views.first().map_or(0, |v| width_of(&v.layout));
        let mut starts = vec![0];
        for v in views {
            assert_eq!(width_of(&v.layout), width, "batches of different input widths");
            assert!(t0 <= t1 && t1 <= v.layout.n_steps + 1, "step range {t0}..{t1}");
            starts.push(starts.last().unwrap() + (t1 - t0) * v.layout.n_traj);
        }
        Self { views, mapped, t0, starts, width }
    }

    /// The steps 0..T that were acted on.
    pub fn acted(views: &'a [RolloutView<'a>]) -> Self {
        Self::acted_mapped(views, &MappedInputs::StateGoal)
    }

    /// The final states s_T (for bootstrapping the value at the time limit).
    pub fn last(views: &'a [RolloutView<'a>]) -> Self {
        Self::last_mapped(views, &MappedInputs::StateGoal)
    }

    /// [`PolicyInputs::acted`] under `mapped`.
    pub fn acted_mapped(views: &'a [RolloutView<'a>], mapped: &'a MappedInputs) -> Self {
        let t = views.first().map_or(0, |v| v.layout.n_steps);
        Self::mapped(views, mapped, 0, t)
    }

    /// [`PolicyInputs::last`] under `mapped`.
    pub fn last_mapped(views: &'a [RolloutView<'a>], mapped: &'a MappedInputs) -> Self {
        let t = views.first().map_or(0, |v| v.layout.n_steps);
        Self::mapped(views, mapped, t, t + 1)
    }

    /// First row of view `m`.
    pub fn start_of(&self, m: usize) -> usize {
        self.starts[m]
    }

    fn copy_row(&self, r: usize, out: &mut [f32]) {
        let m = self.starts.partition_point(|&s| s <= r) - 1;
        let v = &self.views[m];
        let (n, sd, gd) = (v.layout.n_traj, v.layout.state_dim, v.layout.goal_dim);
        let k = r - self.starts[m];
        let (t, i) = (self.t0 + k / n, k % n);
        match self.mapped {
            MappedInputs::StateGoal => {
                out[..sd].copy_from_slice(&v.states_at(t)[i * sd..(i + 1) * sd]);
                out[sd..].copy_from_slice(&v.goals()[i * gd..(i + 1) * gd]);
            }
            MappedInputs::State => out.copy_from_slice(&v.states_at(t)[i * sd..(i + 1) * sd]),
            MappedInputs::Features { per_batch, width } => {
                let row = t * n + i;
                out.copy_from_slice(&per_batch[m][row * width..(row + 1) * width]);
            }
        }
    }
}

impl Rows for PolicyInputs<'_> {
    fn width(&self) -> usize {
        self.width
    }
    fn len(&self) -> usize {
        *self.starts.last().unwrap()
    }
    fn copy_rows(&self, start: usize, out: &mut [f32]) {
        for (k, row) in out.chunks_exact_mut(self.width).enumerate() {
            self.copy_row(start + k, row);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{make_env, Env, EnvConfig, Task};
    use crate::nn::categorical;
    use crate::nn::gaussian::log_prob;
    use crate::nn::Activation;

    /// Rollouts of reach-while-avoid on the car (fixed goal) with a small random policy.
    fn batch(inputs: InputMap, policy: &Policy, params: &[f32]) -> (RolloutLayout, Vec<f32>) {
        let cfg = EnvConfig { task: Some(Task::ReachAvoid), horizon: Some(5), ..Default::default() };
        let mut envs = EnvBatch::new(3, 7, || make_env("wheeled", &cfg)).unwrap();
        let layout = RolloutLayout::for_spec(envs.spec(), 3);
        let mut buf = vec![0.0; layout.len()];
        let mut rng = Rng::new(1);
        collect(&mut envs, policy, params, inputs, false, &mut rng, &mut CollectWork::default(), &mut buf)
            .unwrap();
        (layout, buf)
    }

    #[test]
    fn a_policy_that_sees_phi_acts_on_phi_of_each_state_and_learns_from_the_same_rows() {
        let mut rng = Rng::new(2);
        let phi = Mlp::new(&[6, 8, 2], Activation::Relu);
        let phi_params = phi.init(&mut rng, 1.0);
        let policy = Policy::gaussian(2, 2, &[8]);
        let params = policy.init(&mut rng);
        let map = InputMap::Phi { net: &phi, params: &phi_params };
        let (layout, buf) = batch(map, &policy, &params);
        let view = RolloutView::new(layout, 0, &buf).unwrap();
        let views = [view];
        let mapped = MappedInputs::of(map, &views);
        let rows = PolicyInputs::acted_mapped(&views, &mapped);
        assert_eq!((rows.width(), rows.len()), (2, 15));
        let mut got = vec![0.0; 15 * 2];
        rows.copy_rows(0, &mut got);
        let mut want = vec![0.0; 15 * 2];
        phi.forward(&phi_params, &view.states()[..15 * 6], 15, &mut MlpWork::default(), &mut want);
        assert_eq!(got, want, "the learner's rows are φ(s_t) in the actor's order");
        // The behaviour log-probabilities were taken at the policy's mean on those rows.
        let mut means = vec![0.0; 15 * 2];
        policy.forward_rows(&params, &rows, &mut MlpWork::default(), &mut means);
        let (_, log_std) = policy.split(&params);
        for (r, lp) in view.log_prob().iter().enumerate() {
            let a = &view.actions()[r * 2..r * 2 + 2];
            assert!((log_prob(a, &means[r * 2..r * 2 + 2], log_std) - lp).abs() < 1e-4);
        }
    }

    #[test]
    fn a_policy_that_sees_the_state_alone_gets_no_goal_columns() {
        let policy = Policy::gaussian(6, 2, &[8]);
        let params = policy.init(&mut Rng::new(3));
        let (layout, buf) = batch(InputMap::State, &policy, &params);
        let views = [RolloutView::new(layout, 0, &buf).unwrap()];
        let rows = PolicyInputs::last_mapped(&views, &MappedInputs::State);
        let mut got = vec![0.0; 3 * 6];
        rows.copy_rows(0, &mut got);
        assert_eq!(got, views[0].states_at(5));
        assert_eq!(InputMap::StateGoal.width(6, 6), 12);
    }

    /// A contextual bandit with 3 options: the state is a fixed random context in [-1, 1]²,
    /// option 0 pays 1 where x < 0, option 2 where x > 0 (the reward shows which index arrived).
    struct Bandit {
        spec: EnvSpec,
        state: [f32; 2],
    }

    impl Bandit {
        fn new() -> Self {
            let spec = EnvSpec {
                name: "bandit",
                state_dim: 2,
                action_dim: 1,
                goal_dim: 0,
                action_low: vec![0.0],
                action_high: vec![2.0],
                horizon: 6,
                epsilon: 0.0,
                choices: Some(3),
            };
            Self { spec, state: [0.0; 2] }
        }
    }

    impl Env for Bandit {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
            self.state = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            state.copy_from_slice(&self.state);
        }
        fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
            self.state.copy_from_slice(state);
            Ok(())
        }
        fn state(&self, out: &mut [f32]) {
            out.copy_from_slice(&self.state);
        }
        fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
            next_state.copy_from_slice(&self.state);
            let best = if self.state[0] < 0.0 { 0 } else { 2 };
            (categorical::action_index(action[0], 3) == best) as u8 as f32
        }
        fn sample_goal(&mut self, _rng: &mut Rng, _goal: &mut [f32]) {}
    }

    /// A categorical policy on the bandit's context, away from uniform.
    fn bandit_policy() -> (Policy, Vec<f32>) {
        let policy = Policy::categorical(2, 3, &[8]);
        let mut rng = Rng::new(5);
        let mut params = policy.init(&mut rng);
        params.iter_mut().for_each(|p| *p += rng.range(-1.0, 1.0));
        (policy, params)
    }

    fn bandit_batch(policy: &Policy, params: &[f32], deterministic: bool) -> (RolloutLayout, Vec<f32>) {
        let mut envs = EnvBatch::new(40, 3, || Ok(Box::new(Bandit::new()) as Box<dyn Env>)).unwrap();
        let layout = RolloutLayout::for_spec(envs.spec(), 40);
        let mut buf = vec![0.0; layout.len()];
        let (mut rng, mut work) = (Rng::new(9), CollectWork::default());
        collect(&mut envs, policy, params, InputMap::State, deterministic, &mut rng, &mut work, &mut buf)
            .unwrap();
        (layout, buf)
    }

    #[test]
    fn categorical_samples_are_valid_indices_with_softmax_frequencies() {
        let policy = Policy::categorical(2, 4, &[8]);
        let params = policy.init(&mut Rng::new(1));
        let logits = [1.0f32, 0.0, -1.0, 0.5];
        let rows = 40_000;
        let outputs: Vec<f32> = logits.iter().copied().cycle().take(rows * 4).collect();
        let mut actions = vec![0.0; rows];
        policy.sample(&params, &outputs, &mut Rng::new(11), &mut actions);
        let mut counts = [0usize; 4];
        for &a in &actions {
            counts[categorical::action_index(a, 4)] += 1;
        }
        let mut p = [0.0; 4];
        categorical::softmax(&logits, &mut p);
        for j in 0..4 {
            // 4 standard deviations of a frequency over 40 000 draws is about 0.01.
            let f = counts[j] as f32 / rows as f32;
            assert!((f - p[j]).abs() < 0.01, "option {j}: frequency {f}, probability {}", p[j]);
        }
    }

    #[test]
    fn collect_with_a_categorical_policy_stores_indices_and_their_log_probs() {
        let (policy, params) = bandit_policy();
        let (layout, buf) = bandit_batch(&policy, &params, false);
        assert_eq!(layout.act_dim, 1, "one index per step");
        let views = [RolloutView::new(layout, 0, &buf).unwrap()];
        let rows = PolicyInputs::acted_mapped(&views, &MappedInputs::State);
        let mut logits = vec![0.0; rows.len() * 3];
        policy.forward_rows(&params, &rows, &mut MlpWork::default(), &mut logits);
        let (actions, log_probs) = (views[0].actions(), views[0].log_prob());
        let mut seen = [false; 3];
        for r in 0..rows.len() {
            let a = categorical::action_index(actions[r], 3);
            seen[a] = true;
            let want = categorical::log_prob(&logits[r * 3..r * 3 + 3], a);
            assert!((log_probs[r] - want).abs() < 1e-5, "row {r}: stored {} vs {want}", log_probs[r]);
            assert_eq!(log_probs[r], policy.log_prob(&params, &[actions[r]], &logits[r * 3..r * 3 + 3]));
        }
        assert_eq!(seen, [true; 3], "240 draws from a non-degenerate policy use every option");
        // The environment received the index: the reward is 1 exactly where it was the best one.
        let states = views[0].states();
        for (r, &reward) in views[0].rewards().iter().enumerate() {
            let best = if states[r * 2] < 0.0 { 0.0 } else { 2.0 };
            assert_eq!(reward, (actions[r] == best) as u8 as f32, "row {r}");
        }
        // Deterministic collection takes the most probable option.
        let (layout, buf) = bandit_batch(&policy, &params, true);
        let view = RolloutView::new(layout, 0, &buf).unwrap();
        for (r, &a) in view.actions().iter().enumerate() {
            assert_eq!(a as usize, categorical::argmax(&logits[r * 3..r * 3 + 3]), "row {r}");
        }
    }

    #[test]
    #[should_panic(expected = "choices")]
    fn a_gaussian_policy_is_refused_where_the_environment_offers_choices() {
        let policy = Policy::gaussian(2, 1, &[8]);
        let params = policy.init(&mut Rng::new(1));
        bandit_batch(&policy, &params, false);
    }
}
