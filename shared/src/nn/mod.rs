//! The neural-network core: MLPs over flat `f32` vectors (forward, VJP, JVP, input gradient), the
//! policy with its Gaussian or categorical head, Adam, and safetensors checkpoints.

pub mod adam;
pub mod categorical;
pub mod checkpoint;
pub mod dense;
pub mod gaussian;
pub mod gemm;
pub mod mlp;
pub mod moments;
pub mod policy;
pub mod rows;

pub use adam::Adam;
pub use mlp::{Activation, InferScratch, Mlp, MlpWork};
pub use policy::{Head, Policy};
pub use rows::{Dense, Parts, Rows};
