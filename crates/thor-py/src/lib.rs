//! `thor._tops`: the thin pyo3 layer over `tops-core`.  NumPy in (read-only views, no
//! copy for C-contiguous float64), NumPy out (`into_pyarray`), the GIL released while the
//! core runs, and every core error mapped onto a `thor.errors` class.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use tops_core::{Diagrams, Method, TopsError, TopsParams};

mod frame;
mod neighbours;
mod rect;

pyo3::import_exception!(thor.errors, InvalidCloudError);
pyo3::import_exception!(thor.errors, InvalidParameterError);
pyo3::import_exception!(thor.errors, InvalidFiltrationError);
pyo3::import_exception!(thor.errors, SliceCountError);
pyo3::import_exception!(thor.errors, GridRangeError);
pyo3::import_exception!(thor.errors, DegenerateCloudError);

/// TOPS diagrams as returned to Python: pairs (m, 2) float64 (birth, death) and the
/// per-slice offsets (n_slices + 1,) int64.
type PyDiagrams<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<i64>>);

/// 0-dimensional persistence as returned to Python: pairs (k, 2) float64 (birth, death)
/// and the essential births (c,) float64.
type PyPersistence0<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);

/// The strip table as returned to Python: aligned (n, 3) float64, point cells (n, 2) int64
/// (slice, strip), strip cells (k, 2) int64 (slice, strip), strip point counts (k,) int64,
/// origins (k, 2) float64 (x', min y), terminations (k, 2) float64 (x', max y) and the
/// per-slice offsets (n_slices + 1,) int64.
type PyStripTable<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<i64>>,
    Bound<'py, PyArray2<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<i64>>,
);

/// One `thor.errors` class per kind of refusal.  A cloud too tall for the core's slice
/// limit is a `SliceCountError` and one too wide for its strip limit a `GridRangeError`,
/// the classes the descriptor raises for a tall or wide object at any smaller size, so the
/// class says what is wrong with the object, whatever its magnitude.
fn to_pyerr(e: TopsError) -> PyErr {
    let msg = e.to_string();
    match e {
        TopsError::ExtentTooLarge { axis: "z", .. } => SliceCountError::new_err(msg),
        TopsError::ExtentTooLarge { .. } => GridRangeError::new_err(msg),
        TopsError::EmptyCloud { .. }
        | TopsError::TooManyPoints { .. }
        | TopsError::NonFinite { .. }
        | TopsError::CoordinateTooLarge { .. } => InvalidCloudError::new_err(msg),
        TopsError::InvalidParameter { .. } => InvalidParameterError::new_err(msg),
        TopsError::InvalidFiltration { .. } => InvalidFiltrationError::new_err(msg),
    }
}

/// One `thor.errors` class per kind of kernel refusal (`thor-kernels`).
pub(crate) fn kernel_err(e: thor_kernels::KernelError) -> PyErr {
    use thor_kernels::KernelError;
    let msg = e.to_string();
    match e {
        KernelError::InvalidInput { .. } => InvalidCloudError::new_err(msg),
        KernelError::Degenerate { .. } => DegenerateCloudError::new_err(msg),
        KernelError::InvalidParameter { .. } => InvalidParameterError::new_err(msg),
    }
}

fn parse_method(method: &str) -> PyResult<Method> {
    match method {
        "closed_form" => Ok(Method::ClosedForm),
        "union_find" => Ok(Method::UnionFind),
        other => {
            Err(InvalidParameterError::new_err(format!("method = {other:?}: must be 'closed_form' or 'union_find'")))
        }
    }
}

/// Describe a Python object for an error message: its type, and dtype/shape if an array.
fn describe(obj: &Bound<'_, PyAny>) -> String {
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
    match (obj.getattr("dtype"), obj.getattr("shape")) {
        (Ok(d), Ok(s)) => format!("{ty} with dtype={d} and shape={s}"),
        _ => ty,
    }
}

/// An (n, 3) float64 cloud from Python: borrowed when C-contiguous, copied otherwise.
enum Points<'py> {
    Borrowed(PyReadonlyArray2<'py, f64>),
    Owned(Vec<[f64; 3]>),
}

impl Points<'_> {
    fn as_slice(&self) -> &[[f64; 3]] {
        match self {
            Points::Borrowed(a) => a.as_slice().expect("checked contiguous").as_chunks::<3>().0,
            Points::Owned(v) => v,
        }
    }
}

/// Check that `obj` is an (n, 3) float64 array; `input` names it in errors.
fn points_of<'py>(obj: &Bound<'py, PyAny>, input: &str) -> PyResult<Points<'py>> {
    let arr: PyReadonlyArray2<'py, f64> = obj.extract().map_err(|_| {
        InvalidCloudError::new_err(format!(
            "{input} must be a float64 array of shape (n, 3), got {}; convert with \
             np.asarray({input}, dtype=np.float64)",
            describe(obj)
        ))
    })?;
    let shape = arr.shape();
    if shape[1] != 3 {
        return Err(InvalidCloudError::new_err(format!(
            "{input} has shape ({}, {}): expected (n, 3) with columns x, y, z",
            shape[0], shape[1]
        )));
    }
    if arr.is_c_contiguous() {
        return Ok(Points::Borrowed(arr));
    }
    Ok(Points::Owned(arr.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect()))
}

/// An (m, 2) array from rows.
fn rows2<'py, T: numpy::Element>(py: Python<'py>, rows: Vec<[T; 2]>) -> Bound<'py, PyArray2<T>> {
    let m = rows.len();
    let flat: Vec<T> = rows.into_iter().flatten().collect();
    Array2::from_shape_vec((m, 2), flat).expect("m x 2").into_pyarray(py)
}

fn diagrams_to_py<'py>(py: Python<'py>, d: Diagrams) -> PyDiagrams<'py> {
    let m = d.pairs.len();
    let flat: Vec<f64> = d.pairs.into_iter().flatten().collect();
    let pairs = Array2::from_shape_vec((m, 2), flat).expect("m x 2 pairs").into_pyarray(py);
    let offsets: Vec<i64> = d.offsets.into_iter().map(|o| o as i64).collect();
    (pairs, offsets.into_pyarray(py))
}

#[pymodule]
mod _tops {
    use super::*;

    #[pymodule_export]
    use super::rect::min_area_rectangle;

    #[pymodule_export]
    use crate::frame::{extract_instances, occlusion_boundary};

    // pyo3 exports a const under its Rust name, and Python requires exactly `__version__`.
    #[allow(non_upper_case_globals)]
    #[pymodule_export]
    const __version__: &str = env!("CARGO_PKG_VERSION");

    #[pymodule_export]
    use crate::neighbours::{
        csr_sums, nearest_within, radius_counts, radius_graph, radius_moments, radius_sums, sym3_eigen,
        voxel_downsample,
    };

    /// Most slices a cloud may have (after the alpha rotation); more is a SliceCountError
    /// raised from the extents, before anything is allocated.
    #[pymodule_export]
    const MAX_SLICES: u32 = tops_core::DEFAULT_MAX_SLICES;

    /// Most strips along x a cloud may have, and sigma2 widths along y it may span; more
    /// is a GridRangeError raised from the extents.
    #[pymodule_export]
    const MAX_STRIPS: u32 = tops_core::DEFAULT_MAX_STRIPS;

    /// Largest coordinate magnitude (and sigma1, sigma2) the core accepts: beyond it the
    /// rotation and translation could overflow.  Larger is an InvalidCloudError.
    #[pymodule_export]
    const MAX_MAGNITUDE: f64 = tops_core::MAX_MAGNITUDE;

    /// TOPS diagrams of one cloud.
    ///
    /// points: (n, 3) float64, scaled units (metres x sigma_s), any pose (the -alpha
    /// rotation and first-octant translation happen here).  Returns ``(pairs, offsets)``:
    /// pairs (m, 2) float64 (birth, death), slice i's pairs are
    /// ``pairs[offsets[i]:offsets[i + 1]]``; offsets (n_slices + 1,) int64.
    #[pyfunction]
    #[pyo3(signature = (points, sigma1 = 0.1, sigma2 = 0.025, alpha = std::f64::consts::FRAC_PI_4, method = "closed_form"))]
    fn diagrams<'py>(
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        sigma1: f64,
        sigma2: f64,
        alpha: f64,
        method: &str,
    ) -> PyResult<PyDiagrams<'py>> {
        let method = parse_method(method)?;
        let pts = points_of(points, "points")?;
        let view = pts.as_slice();
        let params = TopsParams::new(sigma1, sigma2, alpha);
        let d = py.detach(|| tops_core::diagrams_with(view, &params, method, "points")).map_err(to_pyerr)?;
        Ok(diagrams_to_py(py, d))
    }

    /// TOPS diagrams of many clouds, in parallel (rayon, deterministic).
    ///
    /// clouds: a sequence of (n_k, 3) float64 arrays.  Returns a list of ``(pairs,
    /// offsets)`` as :func:`diagrams`.  The first bad cloud raises, named ``clouds[k]``.
    #[pyfunction]
    #[pyo3(signature = (clouds, sigma1 = 0.1, sigma2 = 0.025, alpha = std::f64::consts::FRAC_PI_4, method = "closed_form"))]
    fn diagrams_batch<'py>(
        py: Python<'py>,
        clouds: Vec<Bound<'py, PyAny>>,
        sigma1: f64,
        sigma2: f64,
        alpha: f64,
        method: &str,
    ) -> PyResult<Vec<PyDiagrams<'py>>> {
        let method = parse_method(method)?;
        let owned: Vec<Points<'py>> =
            clouds.iter().enumerate().map(|(k, c)| points_of(c, &format!("clouds[{k}]"))).collect::<PyResult<_>>()?;
        let params = TopsParams::new(sigma1, sigma2, alpha);
        let views: Vec<&[[f64; 3]]> = owned.iter().map(Points::as_slice).collect();
        let results = py.detach(|| tops_core::diagrams_batch(&views, &params, method));
        results.into_iter().map(|r| r.map(|d| diagrams_to_py(py, d)).map_err(to_pyerr)).collect()
    }

    /// Rotate by -alpha about y and translate to the first octant: (n, 3) -> (n, 3).
    #[pyfunction]
    #[pyo3(signature = (points, alpha = std::f64::consts::FRAC_PI_4))]
    fn align<'py>(py: Python<'py>, points: &Bound<'py, PyAny>, alpha: f64) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let pts = points_of(points, "points")?;
        let view = pts.as_slice();
        let params = TopsParams { alpha, ..TopsParams::default() };
        params.validate().map_err(to_pyerr)?;
        tops_core::check_cloud("points", view).map_err(to_pyerr)?;
        let out = py.detach(|| tops_core::align(view, alpha));
        let n = out.len();
        let flat: Vec<f64> = out.into_iter().flatten().collect();
        Ok(Array2::from_shape_vec((n, 3), flat).expect("n x 3").into_pyarray(py))
    }

    /// The slices and strips of one cloud, with every strip's origin and termination point.
    ///
    /// points: (n, 3) float64 as :func:`diagrams`.  Returns ``(aligned, point_cells,
    /// strip_cells, counts, origins, terminations, offsets)``: the aligned cloud (n, 3)
    /// float64; each point's (slice i, strip j) (n, 2) int64; each non-empty strip's (i, j)
    /// (k, 2) int64, sorted by (i, j); its number of points (k,) int64; its origin
    /// (x', min y) and termination (x', max y) (k, 2) float64, x' = (j + 1) * sigma2 (the
    /// paper's z, i * sigma1 + eps1 or + eps2, is left out); slice i's strips are
    /// ``offsets[i]:offsets[i + 1]``, offsets (n_slices + 1,) int64.  The diagrams are
    /// (x', x' + t_y - o_y) per strip, bit for bit.
    #[pyfunction]
    #[pyo3(signature = (points, sigma1 = 0.1, sigma2 = 0.025, alpha = std::f64::consts::FRAC_PI_4))]
    fn strip_table<'py>(
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        sigma1: f64,
        sigma2: f64,
        alpha: f64,
    ) -> PyResult<PyStripTable<'py>> {
        let pts = points_of(points, "points")?;
        let view = pts.as_slice();
        let params = TopsParams::new(sigma1, sigma2, alpha);
        params.validate().map_err(to_pyerr)?;
        tops_core::check_cloud("points", view).map_err(to_pyerr)?;
        let (aligned, cells, table) = py
            .detach(|| {
                let aligned = tops_core::align(view, alpha);
                tops_core::check_extent("points", &aligned, &params)?;
                let table = tops_core::strip_table(&aligned, &params)?;
                let cells: Vec<[i64; 2]> = aligned
                    .iter()
                    .map(|p| {
                        let i = tops_core::slice_index(p[2], sigma1);
                        let j = tops_core::strip_index(p[0], sigma2);
                        [i64::from(i), i64::from(j)]
                    })
                    .collect();
                Ok((aligned, cells, table))
            })
            .map_err(to_pyerr)?;
        let n = aligned.len();
        let flat: Vec<f64> = aligned.into_iter().flatten().collect();
        let aligned = Array2::from_shape_vec((n, 3), flat).expect("n x 3").into_pyarray(py);
        let strips = &table.strips;
        let mut offsets = Vec::with_capacity(table.n_slices + 1);
        offsets.push(0i64);
        for i in 0..table.n_slices {
            offsets.push(strips.partition_point(|s| (s.slice as usize) <= i) as i64);
        }
        Ok((
            aligned,
            rows2(py, cells),
            rows2(py, strips.iter().map(|s| [i64::from(s.slice), i64::from(s.strip)]).collect()),
            strips.iter().map(|s| i64::from(s.n_points)).collect::<Vec<_>>().into_pyarray(py),
            rows2(py, strips.iter().map(|s| [s.x, s.y_min]).collect()),
            rows2(py, strips.iter().map(|s| [s.x, s.y_max]).collect()),
            offsets.into_pyarray(py),
        ))
    }

    /// 0-dimensional persistence (union-find, elder rule) of a vertex/edge filtration.
    ///
    /// vertex_values (v,) float64; edges (e, 2) int64 vertex indices; edge_values (e,)
    /// float64 (+inf = never).  Returns ``(pairs (k, 2) float64, essential (c,) float64)``.
    #[pyfunction]
    fn persistence0<'py>(
        py: Python<'py>,
        vertex_values: PyReadonlyArray1<'py, f64>,
        edges: PyReadonlyArray2<'py, i64>,
        edge_values: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<PyPersistence0<'py>> {
        let e = edges.as_array();
        if e.ncols() != 2 || e.nrows() != edge_values.len() {
            return Err(InvalidFiltrationError::new_err(format!(
                "edges has shape ({}, {}) and edge_values has {} values: expected (e, 2) and (e,)",
                e.nrows(),
                e.ncols(),
                edge_values.len()
            )));
        }
        let n = vertex_values.len();
        // Indices are u32 in the core: refuse counts beyond them before converting any.
        if n > u32::MAX as usize || e.nrows() > u32::MAX as usize {
            return Err(InvalidFiltrationError::new_err(format!(
                "{n} vertices and {} edges given: at most {} of each are supported",
                e.nrows(),
                u32::MAX
            )));
        }
        let mut list = Vec::with_capacity(e.nrows());
        for (k, (row, &value)) in e.rows().into_iter().zip(edge_values.as_array().iter()).enumerate() {
            let (a, b) = (row[0], row[1]);
            if a < 0 || b < 0 || a as usize >= n || b as usize >= n {
                return Err(InvalidFiltrationError::new_err(format!(
                    "edge {k} ({a}, {b}) refers to a vertex outside 0..{n}"
                )));
            }
            list.push(tops_core::Edge { a: a as u32, b: b as u32, value });
        }
        let f = tops_core::Filtration { vertex_values: vertex_values.as_array().to_vec(), edges: list };
        let p = py.detach(|| tops_core::persistence0(&f)).map_err(to_pyerr)?;
        let m = p.pairs.len();
        let flat: Vec<f64> = p.pairs.into_iter().flatten().collect();
        let pairs = Array2::from_shape_vec((m, 2), flat).expect("m x 2").into_pyarray(py);
        Ok((pairs, p.essential.into_pyarray(py)))
    }
}
