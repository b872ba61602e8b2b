//! A batch of one preset's environments stepped in Rust, on the calling thread or across rayon's
//! threads where the work pays for the hand-off, writing into fresh numpy arrays.

use crate::arrays;
use arcrl_shared::config;
use arcrl_shared::env::{make_env, Env, EnvError, EnvSpec};
use arcrl_shared::rng::Rng;
use numpy::{Element, IxDyn, PyArray, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use rayon::prelude::*;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Batch steps timed on the calling thread before the batch decides whether threads pay; the
/// fastest of them counts (the first is slowed by cold caches).
const CALIBRATION_STEPS: usize = 3;
/// Below this much sequential work a step stays on the calling thread: handing work to the
/// rayon pool and waiting for it back costs several microseconds.
const PARALLEL_MIN: Duration = Duration::from_micros(40);

fn env_error(e: EnvError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Every preset name `EnvCore` accepts (besides paths of config files).
#[pyfunction]
pub fn preset_names() -> Vec<&'static str> {
    config::preset_names()
}

/// One environment of the batch with its random stream, goal and step count.
struct Slot {
    env: Box<dyn Env>,
    rng: Rng,
    state: Vec<f32>,
    goal: Vec<f32>,
    /// Steps into the episode; None before the first reset.
    steps: Option<usize>,
    reward: f32,
    success: bool,
    /// Whether the new state is inside the task's forbidden region (reach-while-avoid's disc).
    forbidden: bool,
    truncated: bool,
    /// The last state and goal of an episode that ended at this step (before the automatic reset).
    final_state: Vec<f32>,
    final_goal: Vec<f32>,
}

impl Slot {
    fn reset(&mut self) {
        self.env.reset(&mut self.rng, &mut self.state);
        if !self.goal.is_empty() {
            self.env.sample_goal(&mut self.rng, &mut self.goal);
        }
        self.steps = Some(0);
    }

    /// One step with a checked action; at the horizon the episode is truncated and, with
    /// `autoreset`, the next one begins at once (gymnasium's same-step autoreset).
    fn step(&mut self, action: &[f32], horizon: usize, autoreset: bool) -> Result<(), EnvError> {
        let out = self.env.step(action, &self.goal, &mut self.state)?;
        let steps = self.steps.unwrap_or(0) + 1;
        self.steps = Some(steps);
        self.reward = out.reward;
        self.success = out.success;
        self.forbidden = self.env.forbidden(&self.state) == Some(true);
        self.truncated = steps >= horizon;
        if self.truncated && autoreset {
            self.final_state.copy_from_slice(&self.state);
            self.final_goal.copy_from_slice(&self.goal);
            self.reset();
        }
        Ok(())
    }
}

/// The batch proper, behind [`EnvCore`].
struct Batch {
    slots: Vec<Slot>,
    spec: EnvSpec,
    strict: bool,
    autoreset: bool,
    /// A pool of its own when a thread count was asked for; None = rayon's global pool.
    pool: Option<rayon::ThreadPool>,
    threads: usize,
    /// Whether steps run across threads, once calibrated.
    parallel: Option<bool>,
    fastest_step: Duration,
    timed_steps: usize,
}

impl Batch {
    fn run(&mut self, f: impl Fn(usize, &mut Slot) + Send + Sync) {
        let parallel = self.parallel == Some(true);
        let slots = &mut self.slots;
        if !parallel {
            slots.iter_mut().enumerate().for_each(|(i, s)| f(i, s));
            return;
        }
        let chunk = slots.len().div_ceil(self.threads);
        let mut go = move || slots.par_iter_mut().enumerate().with_min_len(chunk).for_each(|(i, s)| f(i, s));
        match &self.pool {
            Some(pool) => pool.install(go),
            None => go(),
        }
    }

    fn reset_all(&mut self) {
        self.run(|_, s| s.reset());
    }

    /// Refuses an action batch before any environment moves, so that an error leaves every
    /// episode where it was.
    fn check(&self, actions: &[f32]) -> PyResult<()> {
        let spec = &self.spec;
        let ad = spec.action_dim;
        if let Some(i) = self.slots.iter().position(|s| s.steps.is_none()) {
            return Err(PyRuntimeError::new_err(format!(
                "{}: environment {i} was never reset; call reset() before step()",
                spec.name
            )));
        }
        if !self.autoreset {
            if let Some(i) = self.slots.iter().position(|s| s.steps >= Some(spec.horizon)) {
                return Err(PyRuntimeError::new_err(format!(
                    "{}: environment {i}'s episode ended at its horizon of {} steps; call reset()",
                    spec.name, spec.horizon
                )));
            }
        }
        arrays::check_finite(actions, ad, "action")?;
        if self.strict {
            for (k, &a) in actions.iter().enumerate() {
                let j = k % ad;
                let (lo, hi) = (spec.action_low[j], spec.action_high[j]);
                if !(lo..=hi).contains(&a) {
                    return Err(PyValueError::new_err(format!(
                        "{}: action[{}, {j}] = {a} is outside the action space [{lo}, {hi}] \
                         (strict_actions refuses it; without it, actions are clipped)",
                        spec.name,
                        k / ad
                    )));
                }
            }
        }
        Ok(())
    }

    fn step_all(&mut self, actions: &[f32]) -> Result<(), EnvError> {
        let (ad, horizon, autoreset) = (self.spec.action_dim, self.spec.horizon, self.autoreset);
        let errors = Mutex::new(None);
        let start = Instant::now();
        self.run(|i, s| {
            if let Err(e) = s.step(&actions[i * ad..(i + 1) * ad], horizon, autoreset) {
                errors.lock().unwrap().get_or_insert(e);
            }
        });
        if self.parallel.is_none() {
            self.calibrate(start.elapsed());
        }
        errors.into_inner().unwrap().map_or(Ok(()), Err)
    }

    fn calibrate(&mut self, took: Duration) {
        self.fastest_step = if self.timed_steps == 0 { took } else { self.fastest_step.min(took) };
        self.timed_steps += 1;
        if self.timed_steps >= CALIBRATION_STEPS {
            self.parallel =
                Some(self.threads > 1 && self.slots.len() > 1 && self.fastest_step >= PARALLEL_MIN);
        }
    }
}

/// A fresh numpy array of `dims` that `fill` writes.
fn array<'py, T: Element + Copy, const D: usize>(
    py: Python<'py>,
    dims: [usize; D],
    fill: impl FnOnce(&mut [T]),
) -> PyResult<Bound<'py, PyAny>> {
    let arr = PyArray::<T, _>::zeros(py, IxDyn(&dims), false);
    // SAFETY: the array was just made here and no other reference to it exists yet.
    fill(unsafe { arr.as_slice_mut() }?);
    Ok(arr.into_any())
}

/// `n` environments of one preset: the native core of `arcrl.ArcrlEnv` (one environment) and
/// `arcrl.ArcrlVectorEnv` (many).
#[pyclass(module = "arcrl._arcrl")]
pub struct EnvCore {
    inner: Mutex<Batch>,
    /// The preset or config file the batch was made from, and the base environment's name.
    preset: String,
    env: String,
    task: Option<String>,
}

impl EnvCore {
    fn batch(&mut self) -> PyResult<&mut Batch> {
        self.inner.get_mut().map_err(|_| PyRuntimeError::new_err("the environment batch is poisoned"))
    }
}

#[pymethods]
impl EnvCore {
    /// `num_envs` environments of preset (or config file) `preset` with `overrides`
    /// (`key=value`, as `arcrl up --set`). `strict_actions` refuses actions outside the box
    /// (otherwise they are clipped, as arcrl's learners rely on); `autoreset` starts the next
    /// episode in the step that ends one; `threads` (None = every core) bounds the stepping.
    #[new]
    #[pyo3(signature = (preset, overrides = Vec::new(), num_envs = 1, strict_actions = false, autoreset = false, threads = None))]
    fn new(
        preset: &str,
        overrides: Vec<String>,
        num_envs: usize,
        strict_actions: bool,
        autoreset: bool,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let cfg = config::load(preset, &overrides).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let mut slots = Vec::with_capacity(num_envs);
        for _ in 0..num_envs {
            let env = make_env(&cfg.env, &cfg.env_config).map_err(env_error)?;
            let (sd, gd) = (env.spec().state_dim, env.spec().goal_dim);
            slots.push(Slot {
                env,
                rng: Rng::new(0),
                state: vec![0.0; sd],
                goal: vec![0.0; gd],
                steps: None,
                reward: 0.0,
                success: false,
                forbidden: false,
                truncated: false,
                final_state: vec![0.0; sd],
                final_goal: vec![0.0; gd],
            });
        }
        let spec = slots[0].env.spec().clone();
        let pool = match threads {
            None => None,
            Some(0) => return Err(PyValueError::new_err("threads must be at least 1 (None: every core)")),
            Some(t) => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .map_err(|e| PyRuntimeError::new_err(format!("a pool of {t} threads: {e}")))?,
            ),
        };
        let threads = threads.unwrap_or_else(rayon::current_num_threads);
        let task = cfg.env_config.task.map(|t| {
            serde_json::to_value(t).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default()
        });
        Ok(Self {
            inner: Mutex::new(Batch {
                slots,
                spec,
                strict: strict_actions,
                autoreset,
                pool,
                threads,
                parallel: if threads == 1 || num_envs == 1 { Some(false) } else { None },
                fastest_step: Duration::ZERO,
                timed_steps: 0,
            }),
            preset: preset.to_string(),
            env: cfg.env.clone(),
            task,
        })
    }

    /// The environments' facts: `name`, `preset`, `env`, `task`, `state_dim`, `action_dim`,
    /// `goal_dim`, `action_low`, `action_high`, `horizon`, `epsilon`, `choices`, `num_envs`, and
    /// `has_forbidden` (the task has a region to stay out of).
    #[getter]
    fn spec<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (preset, env, task) = (self.preset.clone(), self.env.clone(), self.task.clone());
        let b = self.batch()?;
        let s = &b.spec;
        let d = PyDict::new(py);
        d.set_item("name", s.name)?;
        d.set_item("preset", preset)?;
        d.set_item("env", env)?;
        d.set_item("task", task)?;
        d.set_item("state_dim", s.state_dim)?;
        d.set_item("action_dim", s.action_dim)?;
        d.set_item("goal_dim", s.goal_dim)?;
        d.set_item("action_low", s.action_low.clone())?;
        d.set_item("action_high", s.action_high.clone())?;
        d.set_item("horizon", s.horizon)?;
        d.set_item("epsilon", s.epsilon)?;
        d.set_item("choices", s.choices)?;
        d.set_item("num_envs", b.slots.len())?;
        d.set_item("has_forbidden", has_forbidden(b))?;
        Ok(d)
    }

    /// Whether steps run across threads: None until the first steps have been timed.
    #[getter]
    fn parallel(&mut self) -> PyResult<Option<bool>> {
        Ok(self.batch()?.parallel)
    }

    /// Gives environment `i` the random stream of `seeds[i]`: its next episodes follow from it.
    fn seed(&mut self, seeds: Vec<u64>) -> PyResult<()> {
        let b = self.batch()?;
        if seeds.len() != b.slots.len() {
            return Err(PyValueError::new_err(format!(
                "{} seeds for {} environments",
                seeds.len(),
                b.slots.len()
            )));
        }
        for (s, seed) in b.slots.iter_mut().zip(seeds) {
            s.rng = Rng::new(seed);
        }
        Ok(())
    }

    /// Starts a new episode in every environment: `(states (n, state_dim), goals (n, goal_dim))`.
    fn reset<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let b = self.batch()?;
        py.detach(|| b.reset_all());
        let (n, sd, gd) = (b.slots.len(), b.spec.state_dim, b.spec.goal_dim);
        let states = array(py, [n, sd], |o: &mut [f32]| copy_rows(o, &b.slots, sd, |s| &s.state))?;
        let goals = array(py, [n, gd], |o: &mut [f32]| copy_rows(o, &b.slots, gd, |s| &s.goal))?;
        PyTuple::new(py, [states, goals])
    }

    /// Steps every environment with its row of `actions` (float32, `(n, action_dim)`):
    /// `(states, goals, rewards, successes, truncations, final_states, final_goals, forbidden)`:
    /// the final ones None unless an episode ended and was reset in this step, `forbidden`
    /// (whether each new state is inside the task's forbidden region) None for tasks without one.
    fn step<'py>(&mut self, py: Python<'py>, actions: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyTuple>> {
        let b = self.batch()?;
        let (n, sd, gd, ad) = (b.slots.len(), b.spec.state_dim, b.spec.goal_dim, b.spec.action_dim);
        let arr = arrays::float32(actions, "action")?;
        if arr.shape() != [n, ad] {
            return Err(PyValueError::new_err(format!(
                "{}: actions of shape {}, expected ({n}, {ad})",
                b.spec.name,
                arrays::shape_text(arr.shape())
            )));
        }
        let a = arr.as_slice()?;
        b.check(a)?;
        py.detach(|| b.step_all(a)).map_err(env_error)?;
        let b = &*b;
        let states = array(py, [n, sd], |o: &mut [f32]| copy_rows(o, &b.slots, sd, |s| &s.state))?;
        let goals = array(py, [n, gd], |o: &mut [f32]| copy_rows(o, &b.slots, gd, |s| &s.goal))?;
        let rewards = array(py, [n], |o: &mut [f64]| {
            o.iter_mut().zip(&b.slots).for_each(|(o, s)| *o = s.reward as f64)
        })?;
        let success =
            array(py, [n], |o: &mut [bool]| o.iter_mut().zip(&b.slots).for_each(|(o, s)| *o = s.success))?;
        let truncated =
            array(py, [n], |o: &mut [bool]| o.iter_mut().zip(&b.slots).for_each(|(o, s)| *o = s.truncated))?;
        let ended = b.autoreset && b.slots.iter().any(|s| s.truncated);
        let (final_states, final_goals) = if ended {
            (
                array(py, [n, sd], |o: &mut [f32]| copy_rows(o, &b.slots, sd, |s| &s.final_state))?,
                array(py, [n, gd], |o: &mut [f32]| copy_rows(o, &b.slots, gd, |s| &s.final_goal))?,
            )
        } else {
            (py.None().into_bound(py), py.None().into_bound(py))
        };
        let forbidden = if has_forbidden(b) {
            array(py, [n], |o: &mut [bool]| o.iter_mut().zip(&b.slots).for_each(|(o, s)| *o = s.forbidden))?
        } else {
            py.None().into_bound(py)
        };
        PyTuple::new(py, [states, goals, rewards, success, truncated, final_states, final_goals, forbidden])
    }

    /// The goal part of the reward for rows of achieved states and desired goals (what a step
    /// adds to the environment's own reward, which only the pusher's `shaped_reward` has).
    fn goal_reward<'py>(
        &mut self,
        py: Python<'py>,
        achieved: &Bound<'py, PyAny>,
        desired: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let Pairs { env, rows, achieved: a, desired: d } = self.pairs(achieved, desired)?;
        array(py, [rows], |o: &mut [f64]| {
            for (i, o) in o.iter_mut().enumerate() {
                *o = env.goal_reward(row(&a, i, rows), row(&d, i, rows)) as f64;
            }
        })
    }

    /// Whether each row of achieved states reaches its desired goal.
    fn goal_success<'py>(
        &mut self,
        py: Python<'py>,
        achieved: &Bound<'py, PyAny>,
        desired: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let Pairs { env, rows, achieved: a, desired: d } = self.pairs(achieved, desired)?;
        array(py, [rows], |o: &mut [bool]| {
            for (i, o) in o.iter_mut().enumerate() {
                *o = env.success(row(&a, i, rows), row(&d, i, rows));
            }
        })
    }
}

/// Whether the batch's task has a forbidden region.
fn has_forbidden(b: &Batch) -> bool {
    let s = &b.slots[0];
    s.env.forbidden(&s.state).is_some()
}

/// Row `i` of `rows` equal rows in `v`.
fn row(v: &[f32], i: usize, rows: usize) -> &[f32] {
    let w = v.len() / rows.max(1);
    &v[i * w..(i + 1) * w]
}

/// Checked rows of achieved states and desired goals, with the environment that scores them.
struct Pairs<'a> {
    env: &'a dyn Env,
    rows: usize,
    achieved: Vec<f32>,
    desired: Vec<f32>,
}

impl EnvCore {
    /// Checked rows of achieved states and desired goals, of one count.
    fn pairs(&mut self, achieved: &Bound<'_, PyAny>, desired: &Bound<'_, PyAny>) -> PyResult<Pairs<'_>> {
        let b = self.batch()?;
        let (sd, gd) = (b.spec.state_dim, b.spec.goal_dim);
        if gd == 0 {
            return Err(PyValueError::new_err(format!("{} has no goals", b.spec.name)));
        }
        let a = arrays::float32(achieved, "achieved_goal")?;
        let d = arrays::float32(desired, "desired_goal")?;
        let (na, _) = arrays::rows_of(a.shape(), sd, "achieved_goal")?;
        let (nd, _) = arrays::rows_of(d.shape(), gd, "desired_goal")?;
        if na != nd {
            return Err(PyValueError::new_err(format!("{na} achieved goals for {nd} desired goals")));
        }
        let (a, d) = (a.as_slice()?.to_vec(), d.as_slice()?.to_vec());
        arrays::check_finite(&a, sd, "achieved_goal")?;
        arrays::check_finite(&d, gd, "desired_goal")?;
        Ok(Pairs { env: b.slots[0].env.as_ref(), rows: na, achieved: a, desired: d })
    }
}

/// Copies each slot's row (`pick`, `width` floats) into `out`.
fn copy_rows(out: &mut [f32], slots: &[Slot], width: usize, pick: impl Fn(&Slot) -> &Vec<f32>) {
    if width == 0 {
        return;
    }
    for (o, s) in out.chunks_exact_mut(width).zip(slots) {
        o.copy_from_slice(pick(s));
    }
}
