//! Launching and supervising a run on one host: `arcrl up` ([`up`]) with its process supervisor
//! ([`supervisor`]) and shared-memory hygiene ([`shm`]), the in-process trainer `arcrl train`
//! ([`train`]), and the live dashboard `arcrl monitor` ([`monitor`]).

pub mod monitor;
pub mod shm;
pub mod supervisor;
pub mod train;
pub mod up;
