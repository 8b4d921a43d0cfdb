//! Voxel-grid downsampling, Open3D's grid: anchored at the cloud's minimum minus half a
//! voxel, cell `trunc((p - origin) / voxel)` (dividing, not multiplying by the inverse),
//! one centroid per occupied voxel in lexicographic (x, y, z) cell order.  Each voxel's
//! coordinates (and colours) are summed in input order from 0 and divided by the count,
//! exactly as `numpy.bincount` does, so the output equals the NumPy implementation bit for
//! bit.

use crate::error::{KernelError, Result};
use crate::grid::check_points;

/// Largest number of cells (product over the axes) the grid may span.
const MAX_CELLS: f64 = 4_611_686_018_427_387_904.0; // 2^62

/// The downsampled cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct Voxels {
    /// Centroid of every occupied voxel, voxels in lexicographic cell order.
    pub points: Vec<[f64; 3]>,
    /// Whether any point of the voxel was flagged (all false without flags).
    pub flags: Vec<bool>,
    /// Mean colour of every voxel, if colours were given.
    pub colors: Option<Vec<[f64; 3]>>,
}

/// Downsample `points` (named `input` in errors) with voxel edge `voxel_size`; `flags` and
/// `colors`, if given, have one entry per point.
pub fn voxel_downsample(
    input: &str,
    points: &[[f64; 3]],
    voxel_size: f64,
    flags: Option<&[bool]>,
    colors: Option<&[[f64; 3]]>,
) -> Result<Voxels> {
    if !(voxel_size.is_finite() && voxel_size > 0.0) {
        return Err(KernelError::InvalidParameter {
            name: "voxel_size",
            value: format!("{voxel_size:?}"),
            problem: "must be a finite number > 0 (the points' unit)".into(),
        });
    }
    check_points(input, points)?;
    let n = points.len();
    if let Some(f) = flags {
        if f.len() != n {
            return Err(KernelError::InvalidInput {
                input: "boundary".into(),
                problem: format!("has {} flags for {n} points: give one bool per point", f.len()),
            });
        }
    }
    if let Some(c) = colors {
        if c.len() != n {
            return Err(KernelError::InvalidInput {
                input: "colors".into(),
                problem: format!("has {} rows for {n} points: give one (r, g, b) per point", c.len()),
            });
        }
    }
    if n == 0 {
        return Ok(Voxels { points: vec![], flags: vec![], colors: colors.map(|_| vec![]) });
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let origin = lo.map(|m| m - 0.5 * voxel_size);
    let mut dims = [0i64; 3];
    let mut n_cells = 1.0f64;
    for a in 0..3 {
        let top = (hi[a] - origin[a]) / voxel_size;
        if top >= MAX_CELLS {
            n_cells = f64::INFINITY;
            break;
        }
        dims[a] = top as i64 + 1;
        n_cells *= dims[a] as f64;
    }
    if n_cells >= MAX_CELLS {
        return Err(KernelError::InvalidParameter {
            name: "voxel_size",
            value: format!("{voxel_size:?}"),
            problem: format!(
                "too small for {input} spanning {:?}: the grid would exceed 2^62 cells (int64 keys); use a \
                 larger voxel or split the cloud",
                [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]]
            ),
        });
    }
    let key_of = |p: &[f64; 3]| {
        let c = [0, 1, 2].map(|a| ((p[a] - origin[a]) / voxel_size) as i64);
        (c[0] * dims[1] + c[1]) * dims[2] + c[2]
    };
    // (key, index) sorted: within a voxel the points stay in input order.  A grid of
    // fewer than 2^32 cells (any object at millimetre voxels) packs both into one u64,
    // which sorts faster than pairs.
    let keyed: Vec<(i64, u32)> = if n_cells < 4_294_967_296.0 {
        let mut packed: Vec<u64> =
            points.iter().enumerate().map(|(i, p)| ((key_of(p) as u64) << 32) | i as u64).collect();
        packed.sort_unstable();
        packed.into_iter().map(|v| ((v >> 32) as i64, v as u32)).collect()
    } else {
        let mut pairs: Vec<(i64, u32)> = points.iter().enumerate().map(|(i, p)| (key_of(p), i as u32)).collect();
        pairs.sort_unstable();
        pairs
    };
    let mut out_points = Vec::new();
    let mut out_flags = Vec::new();
    let mut out_colors = colors.map(|_| Vec::new());
    let mut start = 0;
    while start < n {
        let key = keyed[start].0;
        let mut end = start;
        let mut sum = [0.0f64; 3];
        let mut col = [0.0f64; 3];
        let mut any = false;
        while end < n && keyed[end].0 == key {
            let i = keyed[end].1 as usize;
            for a in 0..3 {
                sum[a] += points[i][a];
            }
            if let Some(c) = colors {
                for a in 0..3 {
                    col[a] += c[i][a];
                }
            }
            any |= flags.is_some_and(|f| f[i]);
            end += 1;
        }
        let count = (end - start) as f64;
        out_points.push(sum.map(|s| s / count));
        out_flags.push(any);
        if let Some(oc) = out_colors.as_mut() {
            oc.push(col.map(|s| s / count));
        }
        start = end;
    }
    Ok(Voxels { points: out_points, flags: out_flags, colors: out_colors })
}
