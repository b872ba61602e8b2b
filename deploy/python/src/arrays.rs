//! Reading numpy inputs in place and making numpy outputs that Rust fills.

use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

/// `obj` as a C-contiguous float32 array, read in place when it is one. Other floating dtypes
/// and nested sequences are converted once by numpy (a copy); anything else is refused, naming
/// `what` and the dtype.
pub fn float32<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        if a.is_c_contiguous() {
            return Ok(a.readonly());
        }
    }
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| PyTypeError::new_err(format!("{what}: not an array of numbers ({e})")))?;
    let dtype = arr.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if kind != "f" {
        return Err(PyTypeError::new_err(format!(
            "{what}: dtype {}, expected float32 (other floating dtypes are converted)",
            dtype.str()?
        )));
    }
    let arr = np.call_method1("ascontiguousarray", (arr, "float32"))?;
    Ok(arr.cast_into::<PyArrayDyn<f32>>()?.readonly())
}

/// The number of rows of an input that must be `(rows, width)` or, for one row, `(width,)`;
/// whether it was the one-row form. A wrong shape is a `ValueError` naming it.
pub fn rows_of(shape: &[usize], width: usize, what: &str) -> PyResult<(usize, bool)> {
    match shape {
        [w] if *w == width => Ok((1, true)),
        [n, w] if *w == width => Ok((*n, false)),
        _ => Err(PyValueError::new_err(format!(
            "{what}: shape {}, expected (n, {width}) or ({width},)",
            shape_text(shape)
        ))),
    }
}

/// A shape as numpy prints it: `(3, 4)`, `(2,)`, `()`.
pub fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// Refuses NaN and ±Inf with a `ValueError` naming the first one: its row and column in rows of
/// `width`.
pub fn check_finite(values: &[f32], width: usize, what: &str) -> PyResult<()> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let w = width.max(1);
        return Err(PyValueError::new_err(format!(
            "{what}[{}, {}] = {} is not finite",
            i / w,
            i % w,
            values[i]
        )));
    }
    Ok(())
}
