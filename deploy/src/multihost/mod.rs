//! Runs across hosts: `arcrl bridge` carries one run's services between the iceoryx2 shared memory
//! of a host and Zenoh, so that actors on other hosts (`arcrl join`) feed the run's learner.
//!
//! Two roles, one per host:
//! - the **hub** ([`hub`]), beside the learner (`arcrl up` starts it when `pipeline.listen` is
//!   set), listens on the endpoint; it publishes every local policy version on
//!   `arcrl/<run>/policy`, answers `arcrl/<run>/policy/latest` (a late joiner gets the newest
//!   version at once) and `arcrl/<run>/join` (the run's config and a block of actor ids), and
//!   publishes each batch that arrives on `arcrl/<run>/rollouts` into the local rollout service,
//!   where the learner and the representation server take it like any local actor's;
//! - a **spoke** ([`spoke`]), beside remote actors ([`join`] starts it), connects to the endpoint;
//!   it publishes the policy into its host's weights service and forwards its actors' batches.
//!
//! φ and its decoder ψ travel like the policy (`arcrl/<run>/phi`, `arcrl/<run>/psi`, each with a
//! `/latest` query). A spoke republishes them into its host's `arcrl/phi/weights` and
//! `arcrl/psi/weights` and answers that host's `arcrl/phi` and `arcrl/psi` requests from a local
//! replica of the newest version, so no per-state request crosses the network.
//!
//! Rollouts travel with blocking congestion control, so a slow link slows the actors (bounded
//! back-pressure, as locally) instead of dropping batches. Each batch keeps its actor's header
//! and checksum ([`wire`]), which the learner verifies: the checksum is end to end. Zenoh's
//! multicast scouting is off and a hub listens on loopback unless
//! `pipeline.listen_beyond_loopback` ([`security`]).

pub mod bridge;
pub mod hub;
pub mod join;
pub mod security;
pub mod spoke;
pub mod wire;
