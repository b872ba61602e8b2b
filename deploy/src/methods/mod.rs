//! The paper's comparison methods that are not its TRPO-and-representation pipeline and run in
//! the one `arcrl up` process: model-based MPC ([`mpc`]) on reach-while-avoid and option-critic
//! ([`ppoc`]) on the hierarchical tasks. Their config tables are `arcrl_shared::config::methods`.

pub mod mpc;
pub mod ppoc;
