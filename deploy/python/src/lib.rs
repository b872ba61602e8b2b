//! The native half of the `arcrl` Python package (`arcrl._arcrl`): arcrl's environments stepped
//! in batches straight into numpy arrays, φ and ψ evaluated from their safetensors files, and the
//! φ client of a live run. The Python half (`python/arcrl/`) puts gymnasium's API on top.
//!
//! Arrays cross the boundary without element-wise conversion: inputs are read in place from
//! C-contiguous float32 numpy arrays, outputs are fresh numpy arrays filled in place by Rust.
//! Every rejected input raises a Python exception that names the problem; nothing here panics on
//! user input.

mod arrays;
mod envs;
mod phi;

use pyo3::prelude::*;

/// Where relative source paths are looked up after the working directory: the checkout this
/// package was built from (`pip install ./deploy/python` builds in place).
pub(crate) const BUILT_IN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

#[pymodule]
fn _arcrl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<envs::EnvCore>()?;
    m.add_class::<phi::PhiNet>()?;
    m.add_class::<phi::PhiClient>()?;
    m.add_function(wrap_pyfunction!(envs::preset_names, m)?)?;
    m.add_function(wrap_pyfunction!(phi::load_phi, m)?)?;
    m.add_function(wrap_pyfunction!(phi::load_psi, m)?)?;
    m.add("BUILT_IN_ROOT", BUILT_IN)?;
    Ok(())
}
