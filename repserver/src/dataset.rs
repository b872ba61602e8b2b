//! The sliding dataset of fresh trajectories the representation is refitted on.
//!
//! Rollout samples are read in place in shared memory, but the dataset must outlive them (an
//! actor's publisher gets its memory back only when every subscriber releases the sample), so
//! the states and actions of each trajectory are copied out once, on arrival. Every
//! `round(1 / holdout)`-th arriving trajectory goes to the held-out part, deterministically, so
//! the validation loss of every method is measured on the same trajectories.

use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::make_env;
use arcrl_shared::nn::checkpoint::{self, CheckpointError};
use arcrl_shared::repr::ReprConfig;
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::RolloutView;
use arcrl_shared::run_dir::RunDir;
use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::sync::Arc;

/// One trajectory: s_0..s_T and a_0..a_{T−1}.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// `(T+1) × state_dim`.
    pub states: Vec<f32>,
    /// `T × act_dim`.
    pub actions: Vec<f32>,
}

impl Trajectory {
    /// Steps T.
    pub fn steps(&self, act_dim: usize) -> usize {
        self.actions.len() / act_dim.max(1)
    }
}

/// Training and held-out trajectories, each a ring of the newest.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// State dimension.
    pub state_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Training trajectories, oldest first.
    pub train: VecDeque<Arc<Trajectory>>,
    /// Held-out trajectories, oldest first.
    pub held_out: VecDeque<Arc<Trajectory>>,
    /// Trajectories that ever arrived.
    pub arrived: u64,
    cfg: ReprConfig,
}

impl Dataset {
    /// An empty dataset for states of `state_dim` and actions of `act_dim`.
    pub fn new(state_dim: usize, act_dim: usize, cfg: &ReprConfig) -> Self {
        Self {
            state_dim,
            act_dim,
            train: VecDeque::new(),
            held_out: VecDeque::new(),
            arrived: 0,
            cfg: cfg.clone(),
        }
    }

    fn capacity(&self) -> (usize, usize) {
        let held = ((self.cfg.dataset_trajectories as f32 * self.cfg.holdout).round() as usize).max(1);
        (self.cfg.dataset_trajectories - held, held)
    }

    /// Copies every trajectory of `view` in; returns how many went to the training part.
    pub fn ingest(&mut self, view: &RolloutView) -> usize {
        let trajectories = self.trajectories_of(view);
        self.push(trajectories)
    }

    /// The trajectories of `view`, copied out of the sample.
    pub fn trajectories_of(&self, view: &RolloutView) -> Vec<Arc<Trajectory>> {
        let l = view.layout;
        let (sd, ad, n) = (l.state_dim, l.act_dim, l.n_traj);
        assert_eq!((sd, ad), (self.state_dim, self.act_dim), "rollout shape checked by the caller");
        (0..n)
            .map(|i| {
                let mut states = Vec::with_capacity((l.n_steps + 1) * sd);
                for t in 0..=l.n_steps {
                    states.extend_from_slice(&view.states_at(t)[i * sd..(i + 1) * sd]);
                }
                let mut actions = Vec::with_capacity(l.n_steps * ad);
                for t in 0..l.n_steps {
                    let row = (t * n + i) * ad;
                    actions.extend_from_slice(&view.actions()[row..row + ad]);
                }
                Arc::new(Trajectory { states, actions })
            })
            .collect()
    }

    /// Adds `trajectories` in order, every `round(1 / holdout)`-th arrival to the held-out part;
    /// returns how many went to the training part.
    pub fn push(&mut self, trajectories: Vec<Arc<Trajectory>>) -> usize {
        let (cap_train, cap_held) = self.capacity();
        let mut to_train = 0;
        for traj in trajectories {
            let (ring, cap) = if self.cfg.is_held_out(self.arrived) {
                (&mut self.held_out, cap_held)
            } else {
                to_train += 1;
                (&mut self.train, cap_train)
            };
            ring.push_back(traj);
            while ring.len() > cap {
                ring.pop_front();
            }
            self.arrived += 1;
        }
        to_train
    }

    /// A consistent copy to refit on (cheap: the trajectories are shared).
    pub fn snapshot(&self) -> Dataset {
        self.clone()
    }
}

/// Which part of a dataset to sample from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// Training trajectories.
    Train,
    /// Held-out trajectories.
    HeldOut,
}

impl Dataset {
    fn part(&self, split: Split) -> &VecDeque<Arc<Trajectory>> {
        match split {
            Split::Train => &self.train,
            Split::HeldOut => &self.held_out,
        }
    }

    /// Whether `split` has at least one trajectory.
    pub fn has(&self, split: Split) -> bool {
        !self.part(split).is_empty()
    }

    /// `n` states drawn uniformly over the steps s_0..s_T of `split`, `n × state_dim`.
    pub fn sample_states(&self, split: Split, n: usize, rng: &mut Rng) -> Vec<f32> {
        let part = self.part(split);
        let sd = self.state_dim;
        let mut out = Vec::with_capacity(n * sd);
        for _ in 0..n {
            let tr = &part[rng.below(part.len())];
            let t = rng.below(tr.states.len() / sd);
            out.extend_from_slice(&tr.states[t * sd..(t + 1) * sd]);
        }
        out
    }

    /// `n` transitions (s_t, a_t, s_{t+1}) of `split`: three row-major blocks.
    pub fn sample_transitions(&self, split: Split, n: usize, rng: &mut Rng) -> Transitions {
        let part = self.part(split);
        let (sd, ad) = (self.state_dim, self.act_dim);
        let mut tr = Transitions {
            states: Vec::with_capacity(n * sd),
            actions: Vec::with_capacity(n * ad),
            next_states: Vec::with_capacity(n * sd),
        };
        for _ in 0..n {
            let traj = &part[rng.below(part.len())];
            let t = rng.below(traj.steps(ad).max(1));
            tr.states.extend_from_slice(&traj.states[t * sd..(t + 1) * sd]);
            tr.actions.extend_from_slice(&traj.actions[t * ad..(t + 1) * ad]);
            tr.next_states.extend_from_slice(&traj.states[(t + 1) * sd..(t + 2) * sd]);
        }
        tr
    }

    /// Every state of `split`, `rows × state_dim` (for plots and exports).
    pub fn all_states(&self, split: Split) -> Vec<f32> {
        self.part(split).iter().flat_map(|t| t.states.iter().copied()).collect()
    }
}

/// A batch of transitions.
#[derive(Debug, Clone, Default)]
pub struct Transitions {
    /// s_t, `n × state_dim`.
    pub states: Vec<f32>,
    /// a_t, `n × act_dim`.
    pub actions: Vec<f32>,
    /// s_{t+1}, `n × state_dim`.
    pub next_states: Vec<f32>,
}

/// Saves `data` atomically as safetensors (states and actions of both parts, with their shapes).
pub fn save(data: &Dataset, path: &Path) -> Result<(), CheckpointError> {
    let flat = |part: &VecDeque<Arc<Trajectory>>, states: bool| -> Vec<f32> {
        part.iter().flat_map(|t| if states { t.states.iter() } else { t.actions.iter() }.copied()).collect()
    };
    let steps = data.train.front().or(data.held_out.front()).map_or(0, |t| t.steps(data.act_dim));
    let meta = HashMap::from([
        ("kind".to_string(), "repr_dataset".to_string()),
        ("state_dim".to_string(), data.state_dim.to_string()),
        ("act_dim".to_string(), data.act_dim.to_string()),
        ("steps".to_string(), steps.to_string()),
        ("arrived".to_string(), data.arrived.to_string()),
    ]);
    let (ts, ta, hs, ha) = (
        flat(&data.train, true),
        flat(&data.train, false),
        flat(&data.held_out, true),
        flat(&data.held_out, false),
    );
    checkpoint::save(
        path,
        &[("train_states", &ts), ("train_actions", &ta), ("held_out_states", &hs), ("held_out_actions", &ha)],
        meta,
    )
}

/// Loads what [`save`] wrote, checking its shapes against `state_dim` and `act_dim`.
pub fn load(path: &Path, state_dim: usize, act_dim: usize, cfg: &ReprConfig) -> anyhow::Result<Dataset> {
    let mut ck = checkpoint::load(path)?;
    let bad = |why: String| anyhow::anyhow!("dataset {}: {why}", path.display());
    let num = |k: &str| -> anyhow::Result<usize> {
        ck.metadata.get(k).and_then(|v| v.parse().ok()).ok_or_else(|| bad(format!("metadata `{k}` missing")))
    };
    let (sd, ad, steps) = (num("state_dim")?, num("act_dim")?, num("steps")?);
    if (sd, ad) != (state_dim, act_dim) {
        return Err(bad(format!("state/action dims {sd}/{ad}, the environment has {state_dim}/{act_dim}")));
    }
    let mut data = Dataset::new(sd, ad, cfg);
    data.arrived = num("arrived")? as u64;
    for (part, s, a) in
        [("train", "train_states", "train_actions"), ("held_out", "held_out_states", "held_out_actions")]
    {
        let states = ck.tensors.remove(s).ok_or_else(|| bad(format!("tensor `{s}` missing")))?;
        let actions = ck.tensors.remove(a).ok_or_else(|| bad(format!("tensor `{a}` missing")))?;
        let (ls, la) = ((steps + 1) * sd, steps * ad);
        let n = states.len().checked_div(ls).unwrap_or(0);
        if states.len() != n * ls || actions.len() != n * la {
            return Err(bad(format!(
                "`{part}` holds {} state and {} action floats: not trajectories of {steps} steps",
                states.len(),
                actions.len()
            )));
        }
        let ring = if part == "train" { &mut data.train } else { &mut data.held_out };
        for i in 0..n {
            ring.push_back(Arc::new(Trajectory {
                states: states[i * ls..(i + 1) * ls].to_vec(),
                actions: actions[i * la..(i + 1) * la].to_vec(),
            }));
        }
    }
    Ok(data)
}

/// Loads the dataset the server of the run in `run_dir` saved, with the state and action
/// dimensions of the run's environment (for figures and offline fits on the same data).
pub fn load_run_dataset(run_dir: &Path, cfg: &TrainConfig) -> anyhow::Result<Dataset> {
    let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
    load(&RunDir::new(run_dir).dataset(), spec.state_dim, spec.action_dim, &cfg.repr)
}
