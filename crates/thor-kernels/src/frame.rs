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
use std::hash::{BuildHasherDefault, Hash, Hasher};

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

/// A hasher for integer labels: one multiply per key (Fibonacci hashing), folded so the
/// low bits the table indexes with depend on every bit of the label.  Labels come from the
/// caller's own segmentation, so no protection against crafted collisions is needed.
#[derive(Default)]
struct LabelHasher(u64);

impl Hasher for LabelHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    #[inline]
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    }
    #[inline]
    fn write_u8(&mut self, v: u8) {
        self.write_u64(u64::from(v));
    }
    #[inline]
    fn write_u16(&mut self, v: u16) {
        self.write_u64(u64::from(v));
    }
    #[inline]
    fn write_u32(&mut self, v: u32) {
        self.write_u64(u64::from(v));
    }
    #[inline]
    fn write_i8(&mut self, v: i8) {
        self.write_u64(v as u64);
    }
    #[inline]
    fn write_i16(&mut self, v: i16) {
        self.write_u64(v as u64);
    }
    #[inline]
    fn write_i32(&mut self, v: i32) {
        self.write_u64(v as u64);
    }
    #[inline]
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }
    #[inline]
    fn finish(&self) -> u64 {
        self.0 ^ (self.0 >> 29)
    }
}

/// Slot of a background label in the label -> slot map.
const BACKGROUND: u32 = u32::MAX;

/// A maximal run of one instance's pixels along a row.
#[derive(Debug, Clone, Copy)]
struct Run {
    row: usize,
    /// First column.
    c0: usize,
    /// One past the last column.
    c1: usize,
    slot: u32,
}

/// The frame cut into runs of equal labels: the instance runs in row-major order, and per
/// instance slot (numbered by first appearance) its label and pixel count.
struct Runs<L> {
    runs: Vec<Run>,
    ids: Vec<L>,
    n_pixels: Vec<usize>,
}

/// One past the last column of the run of `own` starting at `start` in `row`.
#[inline(always)]
fn run_end<L: Label>(row: &[L], start: usize, own: L) -> usize {
    const CHUNK: usize = 16;
    let mut i = start + 1;
    // Whole chunks first: a branch-free compare of 16 labels vectorizes.
    while i + CHUNK <= row.len() && !row[i..i + CHUNK].iter().fold(false, |any, &x| any | (x != own)) {
        i += CHUNK;
    }
    while i < row.len() && row[i] == own {
        i += 1;
    }
    i
}

fn runs_of<D, L: Label>(frame: &Frame<'_, D, L>, background: &[L]) -> Result<Runs<L>> {
    let (h, w) = (frame.height, frame.width);
    let mut slot_of: HashMap<L, u32, BuildHasherDefault<LabelHasher>> = HashMap::default();
    for &b in background {
        slot_of.insert(b, BACKGROUND);
    }
    let mut out = Runs { runs: Vec::new(), ids: Vec::new(), n_pixels: Vec::new() };
    for (r, row) in frame.labels.chunks_exact(w).enumerate().take(h) {
        let mut c0 = 0;
        while c0 < w {
            let own = row[c0];
            let c1 = run_end(row, c0, own);
            let next = out.ids.len();
            let slot = *slot_of.entry(own).or_insert_with(|| next as u32);
            if slot != BACKGROUND {
                if slot as usize == next {
                    if next == BACKGROUND as usize {
                        return Err(KernelError::InvalidInput {
                            input: "labels".to_string(),
                            problem: format!("has more than {} instance ids; relabel the instances", BACKGROUND - 1),
                        });
                    }
                    out.ids.push(own);
                    out.n_pixels.push(0);
                }
                out.n_pixels[slot as usize] += c1 - c0;
                out.runs.push(Run { row: r, c0, c1, slot });
            }
            c0 = c1;
        }
    }
    Ok(out)
}

/// The occlusion test of a pixel of label `own` at `z - margin = limit` against its
/// neighbour `nb` (an invalid depth on either side compares false).
#[inline(always)]
fn occluded_by<D: DepthSample, L: Label>(
    frame: &Frame<'_, D, L>,
    background: &[L],
    params: &DepthParams,
    own: L,
    limit: f64,
    nb: usize,
) -> bool {
    let other = frame.labels[nb];
    other != own && !background.contains(&other) && params.metres(frame.depth[nb]) < limit
}

/// Visit every pixel of `run` with its metres (NaN if invalid) and its boundary flag; the
/// flag is only computed (`want(z)`) for the pixels the caller keeps.
#[inline(always)]
fn visit_run<D: DepthSample, L: Label>(
    frame: &Frame<'_, D, L>,
    background: &[L],
    params: &DepthParams,
    run: &Run,
    want: impl Fn(f64) -> bool,
    mut emit: impl FnMut(usize, usize, f64, bool),
) {
    let (h, w) = (frame.height, frame.width);
    let (r, c0, c1) = (run.row, run.c0, run.c1);
    let border_row = r == 0 || r + 1 == h;
    let base = r * w;
    let own = frame.labels[base + c0];
    for c in c0..c1 {
        let idx = base + c;
        let z = params.metres(frame.depth[idx]);
        if !want(z) {
            continue;
        }
        // Within a run the left and right neighbours share the label, except past its ends.
        let limit = z - params.margin;
        let boundary = border_row
            || c == 0
            || c + 1 == w
            || occluded_by(frame, background, params, own, limit, idx - w)
            || occluded_by(frame, background, params, own, limit, idx + w)
            || (c == c0 && occluded_by(frame, background, params, own, limit, idx - 1))
            || (c + 1 == c1 && occluded_by(frame, background, params, own, limit, idx + 1));
        emit(idx, c, z, boundary);
    }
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
    let runs = runs_of(frame, background)?;
    // Sized by the labelled pixel count: no reallocation while filling.
    let mut instances: Vec<Instance<L>> = runs
        .ids
        .iter()
        .zip(&runs.n_pixels)
        .map(|(&id, &n)| Instance {
            id,
            n_pixels: n,
            points: Vec::with_capacity(3 * n),
            boundary: Vec::with_capacity(n),
            pixels: Vec::with_capacity(n),
        })
        .collect();
    for run in &runs.runs {
        let inst = &mut instances[run.slot as usize];
        let ys = y_slope[run.row];
        // NaN (invalid) is skipped, and so is +inf (a valid reading only for max = +inf).
        visit_run(frame, background, params, run, f64::is_finite, |idx, c, z, boundary| {
            inst.points.extend_from_slice(&[x_slope[c] * z, ys * z, z]);
            inst.boundary.push(boundary);
            inst.pixels.push(idx as i64);
        });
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
    let runs = runs_of(frame, background)?;
    let mut out = vec![false; frame.height * frame.width];
    for run in &runs.runs {
        visit_run(frame, background, params, run, |_| true, |idx, _, _, boundary| out[idx] = boundary);
    }
    Ok(out)
}

/// A colour channel value: `u8` in 0..=255 becomes `v as f64 / 255.0`, floats (already in
/// [0, 1]) are widened exactly -- NumPy's `astype(np.float64)` and `/= 255.0`.
pub trait ColorSample: Copy + Send + Sync {
    /// The value as a float in [0, 1] (for in-range input).
    fn to_unit(self) -> f64;
}

impl ColorSample for u8 {
    #[inline(always)]
    fn to_unit(self) -> f64 {
        f64::from(self) / 255.0
    }
}

impl ColorSample for f32 {
    #[inline(always)]
    fn to_unit(self) -> f64 {
        f64::from(self)
    }
}

impl ColorSample for f64 {
    #[inline(always)]
    fn to_unit(self) -> f64 {
        self
    }
}

/// The colours `[r0, g0, b0, r1, ...]` of flat pixel indices `pixels` in an RGB image of
/// `color.len() / 3` pixels stored row-major, channels last.
pub fn gather_colors<C: ColorSample>(color: &[C], pixels: &[i64]) -> Result<Vec<f64>> {
    if !color.len().is_multiple_of(3) {
        return Err(KernelError::InvalidInput {
            input: "color".to_string(),
            problem: format!("has {} values, not 3 channels per pixel; pass an (H, W, 3) image", color.len()),
        });
    }
    let (rgb, _) = color.as_chunks::<3>();
    let mut out = Vec::with_capacity(3 * pixels.len());
    for &p in pixels {
        let px = usize::try_from(p).ok().and_then(|i| rgb.get(i)).ok_or_else(|| KernelError::InvalidInput {
            input: "pixels".to_string(),
            problem: format!("index {p} is outside the {}-pixel colour image; pass the frame's own pixels", rgb.len()),
        })?;
        out.extend_from_slice(&[px[0].to_unit(), px[1].to_unit(), px[2].to_unit()]);
    }
    Ok(out)
}
