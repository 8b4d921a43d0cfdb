//! Bindings of `thor-kernels`' neighbourhood and voxel kernels: read-only NumPy views in,
//! NumPy arrays out, the GIL released while a kernel runs, `KernelError`s mapped onto
//! `thor.errors` classes (bad arrays: `InvalidCloudError`; bad radius or voxel size:
//! `InvalidParameterError`).

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

use super::{describe, kernel_err, points_of, InvalidCloudError};

/// CSR graph and offset moments as returned to Python: offsets (n + 1,) int64, indices
/// (m,) int64, first moments (n, 3) float64, second moments (n, 6) float64.
type PyGraph<'py> =
    (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// A voxelized cloud as returned to Python: centroids (m, 3), flags (m,), colours (m, 3) or None.
type PyVoxels<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<bool>>, Option<Bound<'py, PyArray2<f64>>>);

/// Counts (n,), first (n, 3) and second (n, 6) moments as returned to Python.
type PyMoments<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// Eigenvalues (n, 3) and smallest-eigenvalue unit vectors (n, 3) as returned to Python.
type PyEigen<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

fn rows_to_py<'py, const K: usize>(py: Python<'py>, rows: Vec<[f64; K]>) -> Bound<'py, PyArray2<f64>> {
    let m = rows.len();
    let flat: Vec<f64> = rows.into_iter().flatten().collect();
    Array2::from_shape_vec((m, K), flat).expect("m x K").into_pyarray(py)
}

/// A 1-D int64 array from Python, as a Vec; `input` names it in errors.
fn int64_vector(obj: &Bound<'_, PyAny>, input: &str) -> PyResult<Vec<i64>> {
    let arr: PyReadonlyArray1<'_, i64> = obj.extract().map_err(|_| {
        InvalidCloudError::new_err(format!(
            "{input} must be a 1-D int64 array, got {}; convert with np.asarray({input}, dtype=np.int64)",
            describe(obj)
        ))
    })?;
    Ok(arr.as_array().to_vec())
}

/// Number of other points within ``radius`` (closed ball) of every point: (n,) int64.
#[pyfunction]
#[pyo3(signature = (points, radius, *, name = "points"))]
pub fn radius_counts<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    radius: f64,
    name: &str,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let pts = points_of(points, name)?;
    let view = pts.as_slice();
    let counts = py.detach(|| thor_kernels::radius_counts(name, view, radius)).map_err(kernel_err)?;
    Ok(counts.into_iter().map(i64::from).collect::<Vec<_>>().into_pyarray(py))
}

/// Index of the nearest target strictly within ``radius`` of every query, -1 if none:
/// (q,) int64.  Equal distances go to the smallest index.
#[pyfunction]
pub fn nearest_within<'py>(
    py: Python<'py>,
    targets: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
    radius: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let t = points_of(targets, "targets")?;
    let q = points_of(queries, "queries")?;
    let (tv, qv) = (t.as_slice(), q.as_slice());
    let nearest =
        py.detach(|| thor_kernels::nearest_within("targets", tv, "queries", qv, radius)).map_err(kernel_err)?;
    Ok(nearest.into_iter().map(|j| j.map_or(-1, i64::from)).collect::<Vec<_>>().into_pyarray(py))
}

/// Closed-ball neighbour graph (CSR, self excluded) and offset moments of a cloud:
/// ``(offsets (n + 1,), indices (m,), first (n, 3), second (n, 6))``.
#[pyfunction]
#[pyo3(signature = (points, radius, *, name = "points"))]
pub fn radius_graph<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    radius: f64,
    name: &str,
) -> PyResult<PyGraph<'py>> {
    let pts = points_of(points, name)?;
    let view = pts.as_slice();
    let g = py.detach(|| thor_kernels::radius_graph(name, view, radius)).map_err(kernel_err)?;
    Ok((
        g.offsets.into_iter().map(|o| o as i64).collect::<Vec<_>>().into_pyarray(py),
        g.indices.into_iter().map(i64::from).collect::<Vec<_>>().into_pyarray(py),
        rows_to_py(py, g.first),
        rows_to_py(py, g.second),
    ))
}

/// Neighbour counts (n,) int64 and offset moments (n, 3) / (n, 6) of the closed-ball
/// neighbourhoods, without the graph: ``(counts, first, second)``.
#[pyfunction]
#[pyo3(signature = (points, radius, *, name = "points"))]
pub fn radius_moments<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    radius: f64,
    name: &str,
) -> PyResult<PyMoments<'py>> {
    let pts = points_of(points, name)?;
    let view = pts.as_slice();
    let m = py.detach(|| thor_kernels::radius_moments(name, view, radius)).map_err(kernel_err)?;
    Ok((
        m.counts.into_iter().map(i64::from).collect::<Vec<_>>().into_pyarray(py),
        rows_to_py(py, m.first),
        rows_to_py(py, m.second),
    ))
}

/// Sums (n, k) over every point's closed-ball neighbours (itself excluded) of ``weights``
/// (n, k) float64, without the graph (half stencil).
#[pyfunction]
#[pyo3(signature = (points, radius, weights, *, name = "points"))]
pub fn radius_sums<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    radius: f64,
    weights: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pts = points_of(points, name)?;
    let view = pts.as_slice();
    let w: PyReadonlyArray2<'py, f64> = weights.extract().map_err(|_| {
        InvalidCloudError::new_err(format!(
            "weights must be a float64 array of shape (n, k), got {}; convert with \
             np.asarray(weights, dtype=np.float64)",
            describe(weights)
        ))
    })?;
    let k = w.shape()[1];
    let flat: Vec<f64> = w.as_array().iter().copied().collect();
    let out = py.detach(|| thor_kernels::radius_sums(name, view, radius, &flat, k)).map_err(kernel_err)?;
    let n = out.len() / k.max(1);
    Ok(Array2::from_shape_vec((if k == 0 { view.len() } else { n }, k), out).expect("n x k").into_pyarray(py))
}

/// Sums (n, k) over every point's neighbours of ``weights`` (n, k) float64, for the CSR
/// graph ``offsets`` (n + 1,) / ``indices`` (m,) int64.
#[pyfunction]
pub fn csr_sums<'py>(
    py: Python<'py>,
    offsets: &Bound<'py, PyAny>,
    indices: &Bound<'py, PyAny>,
    weights: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let off = int64_vector(offsets, "offsets")?;
    let idx = int64_vector(indices, "indices")?;
    let w: PyReadonlyArray2<'py, f64> = weights.extract().map_err(|_| {
        InvalidCloudError::new_err(format!(
            "weights must be a float64 array of shape (n, k), got {}; convert with \
             np.asarray(weights, dtype=np.float64)",
            describe(weights)
        ))
    })?;
    let k = w.shape()[1];
    let off: Vec<usize> = off
        .iter()
        .map(|&o| usize::try_from(o))
        .collect::<Result<_, _>>()
        .map_err(|_| InvalidCloudError::new_err("offsets: holds a negative value; offsets must increase from 0"))?;
    let idx: Vec<u32> = idx.iter().map(|&j| u32::try_from(j)).collect::<Result<_, _>>().map_err(|_| {
        InvalidCloudError::new_err("indices: holds a value outside 0..2^32; indices must be point numbers")
    })?;
    let sums = if let Ok(flat) = w.as_slice() {
        py.detach(|| thor_kernels::csr_sums(&off, &idx, flat, k))
    } else {
        let flat: Vec<f64> = w.as_array().iter().copied().collect();
        py.detach(|| thor_kernels::csr_sums(&off, &idx, &flat, k))
    }
    .map_err(kernel_err)?;
    let n = sums.len().checked_div(k).unwrap_or(off.len() - 1);
    Ok(Array2::from_shape_vec((n, k), sums).expect("n x k").into_pyarray(py))
}

/// Voxel-grid downsampling (Open3D's grid, lexicographic voxel order, any-in-voxel flags,
/// mean colours), bit-identical to NumPy: ``(points (m, 3), flags (m,), colors (m, 3) | None)``.
#[pyfunction]
#[pyo3(signature = (points, voxel_size, boundary = None, colors = None, *, name = "points"))]
pub fn voxel_downsample<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    voxel_size: f64,
    boundary: Option<&Bound<'py, PyAny>>,
    colors: Option<&Bound<'py, PyAny>>,
    name: &str,
) -> PyResult<PyVoxels<'py>> {
    let pts = points_of(points, name)?;
    let flags: Option<PyReadonlyArray1<'py, bool>> = boundary
        .map(|b| {
            b.extract().map_err(|_| {
                InvalidCloudError::new_err(format!(
                    "boundary must be a 1-D bool array, got {}; convert with np.asarray(boundary, dtype=bool)",
                    describe(b)
                ))
            })
        })
        .transpose()?;
    let flag_vec: Option<Vec<bool>> = flags.as_ref().map(|f| f.as_array().to_vec());
    let cols = colors.map(|c| points_of(c, "colors")).transpose()?;
    let view = pts.as_slice();
    let cview = cols.as_ref().map(|c| c.as_slice());
    let fview = flag_vec.as_deref();
    let v = py.detach(|| thor_kernels::voxel_downsample(name, view, voxel_size, fview, cview)).map_err(kernel_err)?;
    Ok((rows_to_py(py, v.points), v.flags.into_pyarray(py), v.colors.map(|c| rows_to_py(py, c))))
}

/// Eigenvalues (n, 3), ascending, and unit eigenvectors (n, 3) of the smallest eigenvalue
/// (NaN rows where undefined) of symmetric 3 x 3 matrices given as ``cov6`` (n, 6) float64
/// entries xx, xy, xz, yy, yz, zz.
#[pyfunction]
pub fn sym3_eigen<'py>(py: Python<'py>, cov6: &Bound<'py, PyAny>) -> PyResult<PyEigen<'py>> {
    let arr: PyReadonlyArray2<'py, f64> = cov6.extract().map_err(|_| {
        InvalidCloudError::new_err(format!(
            "cov6 must be a float64 array of shape (n, 6), got {}; convert with np.asarray(cov6, dtype=np.float64)",
            describe(cov6)
        ))
    })?;
    if arr.shape()[1] != 6 {
        return Err(InvalidCloudError::new_err(format!(
            "cov6 has shape ({}, {}): expected (n, 6) with entries xx, xy, xz, yy, yz, zz",
            arr.shape()[0],
            arr.shape()[1]
        )));
    }
    let rows: Vec<[f64; 6]> = match arr.as_slice() {
        Ok(flat) => flat.as_chunks::<6>().0.to_vec(),
        Err(_) => arr.as_array().rows().into_iter().map(|r| std::array::from_fn(|k| r[k])).collect(),
    };
    let (values, vectors) = py.detach(|| thor_kernels::sym3_eigen("cov6", &rows)).map_err(kernel_err)?;
    Ok((rows_to_py(py, values), rows_to_py(py, vectors)))
}
