//! The learner's batch inbox: receives rollout batches from every actor (held in place in shared
//! memory, never copied), validates them, drops those that became too old, and hands out one
//! iteration's worth in a fixed order.
//!
//! Policy lag is handled as [`arcrl_shared::config::PipelineConfig`] documents: batches at most
//! `max_policy_lag` versions old are used with importance correction, older ones are discarded and
//! counted; both show in `metrics.jsonl` (`lag_*`, `discarded`).

use anyhow::Result;
use arcrl_shared::env::EnvSpec;
use arcrl_shared::ipc::{Limits, RolloutHeader, RolloutSubscriber, Transport, Waiter, Wake};
use arcrl_shared::metrics::{fields, MetricsWriter};
use arcrl_shared::rollout::RolloutLayout;
use iceoryx2::prelude::ipc as ipc_service;
use iceoryx2::sample::Sample;
use serde_json::json;
use std::collections::VecDeque;
use std::time::Duration;

/// A rollout batch as received: the sample stays in the actor's shared memory until dropped.
pub type RolloutSample = Sample<ipc_service::Service, [f32], RolloutHeader>;

/// Receives, validates and holds rollout batches until an iteration takes them.
pub struct BatchInbox {
    subscriber: RolloutSubscriber,
    ready: Waiter,
    held: VecDeque<RolloutSample>,
    spec: EnvSpec,
    limits: Limits,
    max_trajectories: usize,
    /// Batches dropped because they became older than the largest accepted policy lag.
    pub discarded: u64,
    /// Batches refused as malformed (wrong shape, version from the future).
    pub rejected: u64,
}

impl BatchInbox {
    /// Subscribes to the run's rollouts for environment `spec`, refusing batches of more than
    /// `max_trajectories` (what one of the run's actors sends); the counters continue from a
    /// resumed learner's.
    pub fn new(
        t: &Transport,
        spec: EnvSpec,
        limits: Limits,
        max_trajectories: usize,
        discarded: u64,
        rejected: u64,
    ) -> Result<Self> {
        Ok(Self {
            subscriber: t.rollout_subscriber()?,
            ready: Waiter::new(t.listener("arcrl/rollouts/ready")?)?,
            held: VecDeque::new(),
            spec,
            limits,
            max_trajectories,
            discarded,
            rejected,
        })
    }

    /// Takes everything that has arrived, keeping at most what the service lets a subscriber
    /// borrow, and refuses (with a `rejected` record) batches the learner at `version` cannot use.
    pub fn receive(&mut self, version: u64, metrics: &mut MetricsWriter) -> Result<()> {
        while self.held.len() < self.limits.borrowed() {
            let Some(s) = self.subscriber.receive().map_err(|e| anyhow::anyhow!("rollout receive: {e:?}"))?
            else {
                break;
            };
            let h = *s.user_header();
            if let Err(why) = self.check(&h, s.payload(), version) {
                self.rejected += 1;
                eprintln!("learner: rejected a rollout: {why}");
                metrics.write(
                    "rejected",
                    version,
                    fields(json!({"actor_id": h.actor_id, "seq": h.seq, "reason": why})),
                )?;
                continue;
            }
            self.held.push_back(s);
        }
        Ok(())
    }

    /// Why the learner at `version` cannot use a batch: a header that does not describe its
    /// payload, bytes changed since they were checksummed, NaN/Inf, another environment's shape,
    /// more trajectories than an actor sends, a version from the future.
    fn check(&self, h: &RolloutHeader, payload: &[f32], version: u64) -> Result<(), String> {
        let l = h.layout(payload.len())?;
        if l != RolloutLayout::for_spec(&self.spec, l.n_traj) {
            return Err(format!("batch of shape {l:?} does not match environment {}", self.spec.name));
        }
        if l.n_traj > self.max_trajectories {
            return Err(format!(
                "batch of {} trajectories; this run's actors send at most {}",
                l.n_traj, self.max_trajectories
            ));
        }
        if h.policy_version > version {
            return Err(format!(
                "policy version {} is from the future (learner at {version})",
                h.policy_version
            ));
        }
        h.check_payload(payload)
    }

    /// Drops what became older than `max_lag` versions now that the learner is at `version`.
    pub fn drop_stale(&mut self, version: u64, max_lag: u64) {
        let mut discarded = 0;
        self.held.retain(|s| {
            let old = version - s.user_header().policy_version > max_lag;
            discarded += old as u64;
            !old
        });
        self.discarded += discarded;
    }

    /// Whether at least `trajectories` trajectories are held.
    pub fn has(&self, trajectories: usize) -> bool {
        self.held_trajectories() >= trajectories
    }

    /// Trajectories held, of versions recent enough to use.
    pub fn held_trajectories(&self) -> usize {
        self.held.iter().map(|s| s.user_header().n_traj as usize).sum()
    }

    /// Blocks until an actor announces a batch, `timeout`, or a termination request.
    pub fn wait(&self, timeout: Duration) -> Result<Wake> {
        Ok(self.ready.wait(timeout)?)
    }

    /// Whether a batch of `version` from every actor `0..actors` is held (the deterministic
    /// mode's iteration).
    pub fn has_every_actor(&self, version: u64, actors: u32) -> bool {
        (0..actors).all(|a| {
            self.held.iter().any(|s| {
                let h = s.user_header();
                h.policy_version == version && h.actor_id == a
            })
        })
    }

    /// The deterministic mode's iteration (call after [`Self::has_every_actor`]): the first batch
    /// of `version` of every actor `0..actors` by (incarnation, seq), in actor order; every other
    /// batch of that version or older (a restarted actor's repeat, an actor beyond the count) is
    /// discarded and counted.
    pub fn take_every_actor(&mut self, version: u64, actors: u32) -> Vec<RolloutSample> {
        let key = |s: &RolloutSample| {
            let h = s.user_header();
            (h.actor_id, h.incarnation, h.seq)
        };
        let mut mine: Vec<RolloutSample> = Vec::new();
        let mut rest = VecDeque::new();
        for s in self.held.drain(..) {
            let h = *s.user_header();
            if h.policy_version > version {
                rest.push_back(s);
            } else if h.policy_version == version && h.actor_id < actors {
                mine.push(s);
            } else {
                self.discarded += 1;
            }
        }
        mine.sort_by_key(key);
        let before = mine.len();
        mine.dedup_by_key(|s| s.user_header().actor_id);
        self.discarded += (before - mine.len()) as u64;
        self.held = rest;
        mine
    }

    /// Whole batches, oldest first, until they hold at least `trajectories` trajectories (call
    /// after [`Self::has`]); sorted by (version, actor, incarnation, seq) so that the update does
    /// not depend on arrival order (float sums).
    pub fn take(&mut self, trajectories: usize) -> Vec<RolloutSample> {
        let mut taken = Vec::new();
        let mut got = 0;
        while got < trajectories {
            let Some(s) = self.held.pop_front() else { break };
            got += s.user_header().n_traj as usize;
            taken.push(s);
        }
        taken.sort_by_key(|s| {
            let h = s.user_header();
            (h.policy_version, h.actor_id, h.incarnation, h.seq)
        });
        taken
    }
}
