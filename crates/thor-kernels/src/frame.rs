//! Depth frame + instance label map -> per-instance camera-frame clouds with
//! occlusion-boundary flags, in one pass over the image (thor's `frames.extract_instances`;
//! paper Sec. VI-A4 for the back-projection, Sec. IV-D3 for the occlusion boundary).
//!
//! Every float operation is the one the NumPy reference performs, in the same order, so
//! the results are bit-identical to it:
//!
//! - metres `m = raw as f64 * unit`; valid when `m > 0 && m >= min && m <= max` (NaN
//!   compares false); an instance pixel is emitted when it is valid and finite;
//! - the ray slopes `x_slope[c] = (c as f64 - cx) / fx`, `y_slope[r] = (r as f64 - cy) / fy`
//!   and the point `(x_slope[c] * z, y_slope[r] * z, z)`;
//! - a pixel of instance `k` is on the occlusion boundary when it lies on the image border,
//!   or when a 4-neighbour has another label that is not background and a valid depth
//!   `z_n < z - margin` (an invalid depth on either side compares false: it says nothing).
//!
//! Instances come out sorted by id, their pixels in row-major order.

use std::collections::HashMap;
use std::hash::Hash;

use crate::error::{KernelError, Result};

/// A raw depth sample: converted to `f64` exactly as NumPy's `astype(np.float64)` does
/// (round to nearest for integers beyond 2^53, exact otherwise).
pub trait DepthSample: Copy + Send + Sync {
    /// The sample as `f64`.
    fn to_f64(self) -> f64;
}

macro_rules! depth_sample {
    ($($t:ty),*) => {$(
        impl DepthSample for $t {
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    )*};
}
depth_sample!(u8, u16, u32, u64, i8, i16, i32, i64, f32, f64);

/// An instance label: any integer type (compared, hashed and ordered by value).
pub trait Label: Copy + Eq + Ord + Hash + Send + Sync {}
impl<T: Copy + Eq + Ord + Hash + Send + Sync> Label for T {}

/// One registered frame: row-major depth and label images of `height x width` pixels.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a, D, L> {
    /// Raw depth, `height * width` samples.
    pub depth: &'a [D],
    /// Instance ids, `height * width` labels.
    pub labels: &'a [L],
    /// Image rows.
    pub height: usize,
    /// Image columns.
    pub width: usize,
}

/// Pinhole intrinsics in pixels (focal lengths > 0, all finite).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    /// Focal length along x (columns), pixels.
    pub fx: f64,
    /// Focal length along y (rows), pixels.
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
}

/// How raw depth is read and when a neighbour occludes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthParams {
    /// Metres per raw unit (finite, > 0).
    pub unit: f64,
    /// Smallest valid depth, metres (finite, >= 0).
    pub min: f64,
    /// Largest valid depth, metres (> `min`, may be +inf).
    pub max: f64,
    /// Metres by which a neighbour must be nearer to occlude (>= 0, may be +inf).
    pub margin: f64,
}

/// One instance of a frame: its id, its labelled pixel count (valid depth or not) and, for
/// each pixel with a valid depth in row-major order, the point, the boundary flag and the
/// flat pixel index.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance<L> {
    /// The label value.
    pub id: L,
    /// Pixels with this label, valid depth or not.
    pub n_pixels: usize,
    /// Points `[x0, y0, z0, x1, ...]`, metres, OpenCV camera frame (x right, y down, z forward).
    pub points: Vec<f64>,
    /// Occlusion-boundary flag of each point.
    pub boundary: Vec<bool>,
    /// Flat row-major pixel index of each point (increasing).
    pub pixels: Vec<i64>,
}

fn invalid_param(name: &'static str, value: f64, problem: &str) -> KernelError {
    KernelError::InvalidParameter { name, value: format!("{value:?}"), problem: problem.to_string() }
}

impl DepthParams {
    /// Refuse a unit, range or margin outside the documented bounds.
    pub fn validate(&self) -> Result<()> {
        if !(self.unit.is_finite() && self.unit > 0.0) {
            return Err(invalid_param("depth_unit", self.unit, "must be a finite number of metres per raw unit > 0"));
        }
        if !(self.min.is_finite() && self.min >= 0.0) {
            return Err(invalid_param("depth_min", self.min, "must be a finite depth >= 0 metres"));
        }
        if self.max.is_nan() || self.max <= self.min {
            return Err(invalid_param("depth_max", self.max, "must be > depth_min (metres; +inf for no limit)"));
        }
        if self.margin.is_nan() || self.margin < 0.0 {
            return Err(invalid_param("occlusion_margin", self.margin, "must be >= 0 metres"));
        }
        Ok(())
    }

    /// Raw sample -> metres, NaN where invalid (the reference's `raw_to_metres`).
    #[inline(always)]
    fn metres<D: DepthSample>(&self, raw: D) -> f64 {
        let m = raw.to_f64() * self.unit;
        if m > 0.0 && m >= self.min && m <= self.max {
            m
        } else {
            f64::NAN
        }
    }
}

impl Pinhole {
    /// Refuse non-finite values and non-positive focal lengths.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid_param(name, v, "focal length must be a finite number of pixels > 0"));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(invalid_param(name, v, "principal point must be a finite number of pixels"));
            }
        }
        Ok(())
    }
}

impl<D, L> Frame<'_, D, L> {
    /// Refuse an empty image, a pixel count that overflows, and images whose lengths are
    /// not `height * width`.
    pub fn validate(&self) -> Result<()> {
        let bad = |input: &str, problem: String| KernelError::InvalidInput { input: input.to_string(), problem };
        if self.height == 0 || self.width == 0 {
            return Err(bad(
                "frame",
                format!(
                    "image size {}x{} (width x height) is empty; pass images of at least 1x1 pixels",
                    self.width, self.height
                ),
            ));
        }
        // Flat pixel indices are i64 in the output.
        let n = self.height.checked_mul(self.width).filter(|&n| i64::try_from(n).is_ok()).ok_or_else(|| {
            bad("frame", format!("image size {}x{} has more pixels than an index can hold", self.width, self.height))
        })?;
        if self.depth.len() != n {
            return Err(bad(
                "depth",
                format!(
                    "has {} samples, expected height * width = {n}; pass the depth image of this frame",
                    self.depth.len()
                ),
            ));
        }
        if self.labels.len() != n {
            return Err(bad(
                "labels",
                format!(
                    "has {} labels, expected height * width = {n}; pass the label map of this frame",
                    self.labels.len()
                ),
            ));
        }
        Ok(())
    }
}

/// Whether instance pixel `idx` (row `r`, column `c`, label `own`, metres `z`, NaN if
/// invalid) is on the occlusion boundary.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn on_boundary<D: DepthSample, L: Label>(
    frame: &Frame<'_, D, L>,
    background: &[L],
    params: &DepthParams,
    idx: usize,
    r: usize,
    c: usize,
    own: L,
    z: f64,
) -> bool {
    let (h, w) = (frame.height, frame.width);
    if r == 0 || c == 0 || r + 1 == h || c + 1 == w {
        return true;
    }
    let limit = z - params.margin;
    for nb in [idx - w, idx - 1, idx + 1, idx + w] {
        let other = frame.labels[nb];
        if other != own && !background.contains(&other) && params.metres(frame.depth[nb]) < limit {
            return true;
        }
    }
    false
}

/// The instances of a frame with their camera-frame points and boundary flags (module
/// docs), sorted by id; `background` labels are not instances and never occlude.
pub fn extract_instances<D: DepthSample, L: Label>(
    frame: &Frame<'_, D, L>,
    background: &[L],
    camera: &Pinhole,
    params: &DepthParams,
) -> Result<Vec<Instance<L>>> {
    frame.validate()?;
    camera.validate()?;
    params.validate()?;
    let (h, w) = (frame.height, frame.width);
    let x_slope: Vec<f64> = (0..w).map(|c| (c as f64 - camera.cx) / camera.fx).collect();
    let y_slope: Vec<f64> = (0..h).map(|r| (r as f64 - camera.cy) / camera.fy).collect();

    let mut instances: Vec<Instance<L>> = Vec::new();
    let mut slot_of: HashMap<L, usize> = HashMap::new();
    // Labels come in runs along a row: remember the last label's slot (None = background).
    let mut last: Option<(L, Option<usize>)> = None;
    for (r, &ys) in y_slope.iter().enumerate() {
        let row = r * w;
        for (c, &xs) in x_slope.iter().enumerate() {
            let idx = row + c;
            let own = frame.labels[idx];
            let slot = match last {
                Some((l, s)) if l == own => s,
                _ => {
                    let s = if background.contains(&own) {
                        None
                    } else {
                        Some(*slot_of.entry(own).or_insert_with(|| {
                            instances.push(Instance {
                                id: own,
                                n_pixels: 0,
                                points: Vec::new(),
                                boundary: Vec::new(),
                                pixels: Vec::new(),
                            });
                            instances.len() - 1
                        }))
                    };
                    last = Some((own, s));
                    s
                }
            };
            let Some(slot) = slot else { continue };
            let inst = &mut instances[slot];
            inst.n_pixels += 1;
            let z = params.metres(frame.depth[idx]);
            if !z.is_finite() {
                continue; // NaN (invalid) or +inf (a valid reading only for max = +inf)
            }
            inst.boundary.push(on_boundary(frame, background, params, idx, r, c, own, z));
            inst.points.extend_from_slice(&[xs * z, ys * z, z]);
            inst.pixels.push(idx as i64);
        }
    }
    instances.sort_unstable_by_key(|i| i.id); // ids are distinct
    Ok(instances)
}

/// The occlusion-boundary mask (`height * width`, row-major) of every instance pixel,
/// valid depth or not (module docs); background pixels are `false`.
pub fn occlusion_boundary<D: DepthSample, L: Label>(
    frame: &Frame<'_, D, L>,
    background: &[L],
    params: &DepthParams,
) -> Result<Vec<bool>> {
    frame.validate()?;
    params.validate()?;
    let (h, w) = (frame.height, frame.width);
    let mut out = vec![false; h * w];
    for r in 0..h {
        for c in 0..w {
            let idx = r * w + c;
            let own = frame.labels[idx];
            if background.contains(&own) {
                continue;
            }
            let z = params.metres(frame.depth[idx]);
            out[idx] = on_boundary(frame, background, params, idx, r, c, own, z);
        }
    }
    Ok(out)
}
