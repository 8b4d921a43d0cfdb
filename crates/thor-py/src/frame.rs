//! The frame kernels of `thor-kernels` (`frame` module) as `thor._tops.extract_instances`
//! and `thor._tops.occlusion_boundary`: read-only NumPy views in, NumPy arrays out (each
//! instance's own arrays, moved without a copy), the GIL released while the kernel runs,
//! kernel errors mapped onto `thor.errors` classes.

use numpy::ndarray::Array2;
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use thor_kernels::frame::{self, ColorSample, DepthParams, DepthSample, Frame, Label, Pinhole};
use thor_kernels::KernelError;

pyo3::import_exception!(thor.errors, FrameError);
pyo3::import_exception!(thor.errors, InvalidParameterError);
pyo3::import_exception!(thor.errors, DegenerateCloudError);

/// One instance as returned to Python: points (n, 3) float64, boundary (n,) bool, flat
/// pixel indices (n,) int64, colours (n, 3) float64 in [0, 1] or None.
type PyCloud<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<i64>>,
    Option<Bound<'py, PyArray2<f64>>>,
);

/// Every instance: ids (k,) of the label dtype, labelled pixel counts (k,) int64, clouds.
type PyInstances<'py> = (Bound<'py, PyAny>, Bound<'py, PyArray1<i64>>, Vec<PyCloud<'py>>);

fn to_pyerr(e: KernelError) -> PyErr {
    let msg = e.to_string();
    match e {
        KernelError::InvalidInput { .. } => FrameError::new_err(msg),
        KernelError::InvalidParameter { .. } => InvalidParameterError::new_err(msg),
        // Not raised by the frame kernels; mapped as the other bindings map it.
        KernelError::Degenerate { .. } => DegenerateCloudError::new_err(msg),
    }
}

/// The raw depth dtypes the kernel reads in place; others are converted by thor.frames.
enum Depth<'py> {
    U16(PyReadonlyArray2<'py, u16>),
    F32(PyReadonlyArray2<'py, f32>),
    F64(PyReadonlyArray2<'py, f64>),
}

/// The label dtypes the kernel reads in place; others are converted by thor.frames.
enum Labels<'py> {
    U8(PyReadonlyArray2<'py, u8>),
    U16(PyReadonlyArray2<'py, u16>),
    U32(PyReadonlyArray2<'py, u32>),
    U64(PyReadonlyArray2<'py, u64>),
    I32(PyReadonlyArray2<'py, i32>),
    I64(PyReadonlyArray2<'py, i64>),
}

/// The colour dtypes the kernel reads in place; other floats are converted by thor.frames.
enum Color<'py> {
    U8(PyReadonlyArray3<'py, u8>),
    F32(PyReadonlyArray3<'py, f32>),
    F64(PyReadonlyArray3<'py, f64>),
}

/// The flat RGB data of a C-contiguous (H, W, 3) colour image.
enum ColorData<'a> {
    U8(&'a [u8]),
    F32(&'a [f32]),
    F64(&'a [f64]),
}

impl ColorData<'_> {
    fn gather(&self, pixels: &[i64]) -> thor_kernels::Result<Vec<f64>> {
        match self {
            ColorData::U8(c) => frame::gather_colors(c, pixels),
            ColorData::F32(c) => frame::gather_colors(c, pixels),
            ColorData::F64(c) => frame::gather_colors(c, pixels),
        }
    }
}

fn color_of<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Color<'py>> {
    if let Ok(a) = obj.extract() {
        return Ok(Color::U8(a));
    }
    if let Ok(a) = obj.extract() {
        return Ok(Color::F32(a));
    }
    if let Ok(a) = obj.extract() {
        return Ok(Color::F64(a));
    }
    Err(FrameError::new_err(format!(
        "color must be a 3-D (H, W, 3) uint8, float32 or float64 array, got {}; thor.frames.extract_instances \
         converts any uint8 or float colour image",
        dtype_of(obj)
    )))
}

/// The colour image's data, checked to be C-contiguous and (height, width, 3).
fn color_data<'a>(color: &'a Color<'_>, height: usize, width: usize) -> PyResult<ColorData<'a>> {
    fn check<'a, T: ColorSample + Element>(
        arr: &'a PyReadonlyArray3<'_, T>,
        height: usize,
        width: usize,
    ) -> PyResult<&'a [T]> {
        if arr.shape() != [height, width, 3] {
            return Err(FrameError::new_err(format!(
                "colour image shape {:?} must be [{height}, {width}, 3] (H, W, RGB) to match the depth image",
                arr.shape()
            )));
        }
        if !arr.is_c_contiguous() {
            return Err(FrameError::new_err("color must be C-contiguous; pass np.ascontiguousarray(color)"));
        }
        arr.as_slice().map_err(|_| FrameError::new_err("color must be C-contiguous; pass np.ascontiguousarray(color)"))
    }
    Ok(match color {
        Color::U8(a) => ColorData::U8(check(a, height, width)?),
        Color::F32(a) => ColorData::F32(check(a, height, width)?),
        Color::F64(a) => ColorData::F64(check(a, height, width)?),
    })
}

fn dtype_of(obj: &Bound<'_, PyAny>) -> String {
    match (obj.getattr("dtype"), obj.getattr("shape")) {
        (Ok(d), Ok(s)) => format!("dtype={d} and shape={s}"),
        _ => obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into()),
    }
}

fn depth_of<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Depth<'py>> {
    if let Ok(a) = obj.extract() {
        return Ok(Depth::U16(a));
    }
    if let Ok(a) = obj.extract() {
        return Ok(Depth::F32(a));
    }
    if let Ok(a) = obj.extract() {
        return Ok(Depth::F64(a));
    }
    Err(FrameError::new_err(format!(
        "depth must be a 2-D uint16, float32 or float64 array, got {}; thor.frames.extract_instances converts \
         any integer or float depth image",
        dtype_of(obj)
    )))
}

fn labels_of<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Labels<'py>> {
    macro_rules! try_as {
        ($($v:ident),*) => {$(
            if let Ok(a) = obj.extract() {
                return Ok(Labels::$v(a));
            }
        )*};
    }
    try_as!(U8, U16, U32, U64, I32, I64);
    Err(FrameError::new_err(format!(
        "labels must be a 2-D uint8, uint16, uint32, uint64, int32 or int64 array, got {}; \
         thor.frames.extract_instances converts any integer label map",
        dtype_of(obj)
    )))
}

/// A C-contiguous view's data, or a FrameError naming `input`.
fn contiguous<'a, T: Element>(arr: &'a PyReadonlyArray2<'_, T>, input: &str) -> PyResult<&'a [T]> {
    // as_slice alone would also take a Fortran-ordered array, whose data is not row-major.
    let refuse = || FrameError::new_err(format!("{input} must be C-contiguous; pass np.ascontiguousarray({input})"));
    if !arr.is_c_contiguous() {
        return Err(refuse());
    }
    arr.as_slice().map_err(|_| refuse())
}

/// The background ids as the label type (a 1-D array of exactly the label map's dtype).
fn background_of<'py, L: Label + Element>(obj: &Bound<'py, PyAny>, labels: &Bound<'py, PyAny>) -> PyResult<Vec<L>> {
    let arr: PyReadonlyArray1<'py, L> = obj.extract().map_err(|_| {
        FrameError::new_err(format!(
            "background must be a 1-D array of the label map's dtype ({}), got {}",
            dtype_of(labels),
            dtype_of(obj)
        ))
    })?;
    Ok(arr.as_array().to_vec())
}

/// The frame of two views whose shapes must agree.
fn frame_of<'a, D: Element, L: Element>(
    depth: &'a PyReadonlyArray2<'_, D>,
    labels: &'a PyReadonlyArray2<'_, L>,
) -> PyResult<Frame<'a, D, L>> {
    if depth.shape() != labels.shape() {
        return Err(FrameError::new_err(format!(
            "label map shape {:?} differs from depth image shape {:?}; both must come from the same \
             (registered) frame",
            labels.shape(),
            depth.shape()
        )));
    }
    let (height, width) = (depth.shape()[0], depth.shape()[1]);
    Ok(Frame { depth: contiguous(depth, "depth")?, labels: contiguous(labels, "labels")?, height, width })
}

fn extract_typed<'py, D, L>(
    py: Python<'py>,
    depth: &PyReadonlyArray2<'py, D>,
    labels: &PyReadonlyArray2<'py, L>,
    background: &Bound<'py, PyAny>,
    color: Option<&Color<'py>>,
    camera: &Pinhole,
    params: &DepthParams,
) -> PyResult<PyInstances<'py>>
where
    D: DepthSample + Element,
    L: Label + Element,
{
    let bg: Vec<L> = background_of(background, labels.as_any())?;
    let fr = frame_of(depth, labels)?;
    let colors = color.map(|c| color_data(c, fr.height, fr.width)).transpose()?;
    let (instances, rgb) = py
        .detach(|| {
            let instances = frame::extract_instances(&fr, &bg, camera, params)?;
            let rgb = match &colors {
                Some(c) => instances.iter().map(|i| c.gather(&i.pixels).map(Some)).collect::<Result<Vec<_>, _>>()?,
                None => vec![None; instances.len()],
            };
            Ok((instances, rgb))
        })
        .map_err(to_pyerr)?;
    let mut ids = Vec::with_capacity(instances.len());
    let mut counts = Vec::with_capacity(instances.len());
    let mut clouds = Vec::with_capacity(instances.len());
    for (inst, rgb) in instances.into_iter().zip(rgb) {
        ids.push(inst.id);
        counts.push(inst.n_pixels as i64);
        let n = inst.pixels.len();
        let points = Array2::from_shape_vec((n, 3), inst.points).expect("3 coordinates per point").into_pyarray(py);
        let rgb = rgb.map(|c| Array2::from_shape_vec((n, 3), c).expect("3 channels per point").into_pyarray(py));
        clouds.push((points, inst.boundary.into_pyarray(py), inst.pixels.into_pyarray(py), rgb));
    }
    Ok((ids.into_pyarray(py).into_any(), counts.into_pyarray(py), clouds))
}

fn boundary_typed<'py, D, L>(
    py: Python<'py>,
    depth: &PyReadonlyArray2<'py, D>,
    labels: &PyReadonlyArray2<'py, L>,
    background: &Bound<'py, PyAny>,
    params: &DepthParams,
) -> PyResult<Bound<'py, PyArray2<bool>>>
where
    D: DepthSample + Element,
    L: Label + Element,
{
    let bg: Vec<L> = background_of(background, labels.as_any())?;
    let fr = frame_of(depth, labels)?;
    let (h, w) = (fr.height, fr.width);
    let mask = py.detach(|| frame::occlusion_boundary(&fr, &bg, params)).map_err(to_pyerr)?;
    Ok(Array2::from_shape_vec((h, w), mask).expect("one flag per pixel").into_pyarray(py))
}

/// Run `$f` on the typed views of every depth x label dtype pair.
macro_rules! dispatch {
    ($depth:expr, $labels:expr, |$d:ident, $l:ident| $body:expr) => {{
        macro_rules! with_labels {
            ($dd:expr) => {{
                let $d = $dd;
                match $labels {
                    Labels::U8(ref $l) => $body,
                    Labels::U16(ref $l) => $body,
                    Labels::U32(ref $l) => $body,
                    Labels::U64(ref $l) => $body,
                    Labels::I32(ref $l) => $body,
                    Labels::I64(ref $l) => $body,
                }
            }};
        }
        match $depth {
            Depth::U16(ref a) => with_labels!(a),
            Depth::F32(ref a) => with_labels!(a),
            Depth::F64(ref a) => with_labels!(a),
        }
    }};
}

/// Every non-background instance of a frame, sorted by id, with its camera-frame points.
///
/// depth (H, W) uint16/float32/float64 raw (metres = raw x depth_unit), C-contiguous;
/// labels (H, W) uint8/16/32/64 or int32/64, C-contiguous; background (b,) of the labels'
/// dtype; color None or (H, W, 3) uint8 (divided by 255) or float32/float64, C-contiguous.
/// A pixel is emitted when its depth is valid (in [depth_min, depth_max] metres, > 0) and
/// finite.  Returns ``(ids (k,) labels' dtype, n_pixels (k,) int64, [(points (n, 3)
/// float64, boundary (n,) bool, pixels (n,) int64, colours (n, 3) float64 or None) per
/// instance])``.
#[pyfunction]
#[pyo3(signature = (depth, labels, background, color = None, *, fx, fy, cx, cy, depth_unit, depth_min, depth_max, occlusion_margin))]
#[allow(clippy::too_many_arguments)]
pub fn extract_instances<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    background: &Bound<'py, PyAny>,
    color: Option<&Bound<'py, PyAny>>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    depth_unit: f64,
    depth_min: f64,
    depth_max: f64,
    occlusion_margin: f64,
) -> PyResult<PyInstances<'py>> {
    let camera = Pinhole { fx, fy, cx, cy };
    let params = DepthParams { unit: depth_unit, min: depth_min, max: depth_max, margin: occlusion_margin };
    let (dv, lv) = (depth_of(depth)?, labels_of(labels)?);
    let cv = color.map(color_of).transpose()?;
    dispatch!(dv, lv, |d, l| extract_typed(py, d, l, background, cv.as_ref(), &camera, &params))
}

/// The (H, W) bool occlusion-boundary mask of every instance pixel, valid depth or not.
///
/// depth, labels and background as :func:`extract_instances`.
#[pyfunction]
#[pyo3(signature = (depth, labels, background, *, depth_unit, depth_min, depth_max, occlusion_margin))]
#[allow(clippy::too_many_arguments)]
pub fn occlusion_boundary<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    background: &Bound<'py, PyAny>,
    depth_unit: f64,
    depth_min: f64,
    depth_max: f64,
    occlusion_margin: f64,
) -> PyResult<Bound<'py, PyArray2<bool>>> {
    let params = DepthParams { unit: depth_unit, min: depth_min, max: depth_max, margin: occlusion_margin };
    let (dv, lv) = (depth_of(depth)?, labels_of(labels)?);
    dispatch!(dv, lv, |d, l| boundary_typed(py, d, l, background, &params))
}
