//! The neural-network core: MLPs over flat `f32` vectors (forward, VJP, JVP, input gradient), the
//! Gaussian policy, Adam, and safetensors checkpoints.

pub mod adam;
pub mod checkpoint;
pub mod gaussian;
pub mod gemm;
pub mod mlp;
pub mod rows;

pub use adam::Adam;
pub use gaussian::GaussianPolicy;
pub use mlp::{Activation, InferScratch, Mlp, MlpWork};
pub use rows::{Dense, Parts, Rows};
