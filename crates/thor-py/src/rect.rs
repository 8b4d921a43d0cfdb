//! Binding of `thor_kernels::rect`: the exact minimum-area rectangle used by
//! `thor.normalize`.

use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use thor_kernels::KernelError;

use crate::{DegenerateCloudError, InvalidCloudError};

/// A rectangle as returned to Python: axis (2,) and sides (2,), float64.
type PyRectangle<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

/// The minimum-area enclosing rectangle of (n, 2) float64 points: ``(axis, sides)``, the
/// unit direction (2,) of the longer side (``axis[0] >= 0``) and the side lengths (2,),
/// longer first.  Collinear input raises DegenerateCloudError, NaN/inf InvalidCloudError.
#[pyfunction]
pub fn min_area_rectangle<'py>(py: Python<'py>, points: PyReadonlyArray2<'py, f64>) -> PyResult<PyRectangle<'py>> {
    let a = points.as_array();
    if a.ncols() != 2 {
        return Err(InvalidCloudError::new_err(format!(
            "points has shape ({}, {}): expected (n, 2)",
            a.nrows(),
            a.ncols()
        )));
    }
    let pts: Vec<[f64; 2]> = a.rows().into_iter().map(|r| [r[0], r[1]]).collect();
    let r = py.detach(|| thor_kernels::rect::min_area_rectangle(&pts)).map_err(|e| match e {
        KernelError::Degenerate { .. } => DegenerateCloudError::new_err(e.to_string()),
        _ => InvalidCloudError::new_err(e.to_string()),
    })?;
    Ok((Array1::from(r.axis.to_vec()).into_pyarray(py), Array1::from(r.sides.to_vec()).into_pyarray(py)))
}
