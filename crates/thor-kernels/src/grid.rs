//! A uniform grid over a cloud: cell edge just above the query radius, cells keyed by
//! their packed integer coordinates and the points sorted by key once.  No dense 3-D
//! array: the occupied cells are a sorted key list, so a cloud spanning a million radii
//! costs what its points cost.  The 3 x 3 x 3 block around a cell is 9 runs of the sorted
//! points (one per (dx, dy) column: z is the key's lowest field, so cells z - 1 ..= z + 1
//! of a column are consecutive keys), found by two binary searches each.

use crate::error::{KernelError, Result};

/// Bits per axis of a packed cell key (3 x 21 = 63 bits).
const AXIS_BITS: u32 = 21;
/// Largest packed coordinate on one axis.
const AXIS_MAX: i64 = (1 << AXIS_BITS) - 1;
/// Most cells a cloud may span on one axis: coordinates are stored shifted by one so the
/// neighbours of every occupied cell, -1 and +1 on each axis, are valid coordinates.
pub const MAX_CELLS_PER_AXIS: f64 = (AXIS_MAX - 2) as f64;
/// The cell edge is the radius times this: rounding in `(p - origin) / edge` (relative
/// error ~1e-16 of at most 2^21 cells, i.e. < 1e-9 cells) can never put two points within
/// the radius more than one cell apart.
const EDGE_MARGIN: f64 = 1.0 + 1e-6;

/// Refuse a cloud that is not finite or has more points than `u32` indices hold.
pub(crate) fn check_points(input: &str, points: &[[f64; 3]]) -> Result<()> {
    if points.len() > u32::MAX as usize {
        return Err(KernelError::InvalidInput {
            input: input.to_string(),
            problem: format!("{} points given, at most {} are supported; split the cloud", points.len(), u32::MAX),
        });
    }
    if let Some((i, p)) = points.iter().enumerate().find(|(_, p)| !p.iter().all(|v| v.is_finite())) {
        return Err(KernelError::InvalidInput {
            input: input.to_string(),
            problem: format!(
                "point {i} is {p:?}: coordinates must be finite; drop NaN/inf points (invalid depth) first"
            ),
        });
    }
    Ok(())
}

/// Refuse a radius that is not a finite number > 0.
pub(crate) fn check_radius(radius: f64) -> Result<()> {
    if radius.is_finite() && radius > 0.0 {
        return Ok(());
    }
    Err(KernelError::InvalidParameter {
        name: "radius",
        value: format!("{radius:?}"),
        problem: "must be a finite number > 0 (the points' unit)".into(),
    })
}

fn pack(c: [i64; 3]) -> u64 {
    ((c[0] as u64) << (2 * AXIS_BITS)) | ((c[1] as u64) << AXIS_BITS) | (c[2] as u64)
}

/// The grid of one cloud for one radius.
pub(crate) struct Grid {
    origin: [f64; 3],
    edge: f64,
    /// Occupied cells' keys, increasing.
    keys: Vec<u64>,
    /// `starts[c]..starts[c + 1]`: cell c's points in `order` (length `keys.len() + 1`).
    starts: Vec<u32>,
    /// Point indices sorted by (cell key, index).
    pub order: Vec<u32>,
    /// The points in `order`'s order (contiguous runs per column).
    pub sorted: Vec<[f64; 3]>,
    /// Cell (index into `keys`) of every sorted position.
    pub cell_of_sorted: Vec<u32>,
}

impl Grid {
    /// Build the grid of `points` (checked finite) for `radius` (checked > 0).
    pub(crate) fn new(points: &[[f64; 3]], radius: f64) -> Result<Grid> {
        let edge = radius * EDGE_MARGIN;
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if points.is_empty() {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        for a in 0..3 {
            // Finite points: the span is finite or +inf (overflow), never NaN.
            let span = (hi[a] - lo[a]) / edge;
            if span >= MAX_CELLS_PER_AXIS {
                return Err(KernelError::InvalidParameter {
                    name: "radius",
                    value: format!("{radius:?}"),
                    problem: format!(
                        "too small for a cloud spanning {} on axis {a}: the grid would need {span:.3e} cells \
                         on that axis, at most {MAX_CELLS_PER_AXIS} are supported; use a larger radius or \
                         split the cloud",
                        hi[a] - lo[a]
                    ),
                });
            }
        }
        let mut keyed: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let c = [0, 1, 2].map(|a| ((p[a] - lo[a]) / edge).floor() as i64 + 1);
                (pack(c), i as u32)
            })
            .collect();
        keyed.sort_unstable();
        let mut keys = Vec::new();
        let mut starts = Vec::new();
        let mut cell_of_sorted = Vec::with_capacity(keyed.len());
        for (pos, &(k, _)) in keyed.iter().enumerate() {
            if keys.last() != Some(&k) {
                keys.push(k);
                starts.push(pos as u32);
            }
            cell_of_sorted.push((keys.len() - 1) as u32);
        }
        starts.push(keyed.len() as u32);
        let order: Vec<u32> = keyed.iter().map(|&(_, i)| i).collect();
        let sorted = order.iter().map(|&i| points[i as usize]).collect();
        Ok(Grid { origin: lo, edge, keys, starts, order, sorted, cell_of_sorted })
    }

    /// Number of occupied cells.
    pub(crate) fn n_cells(&self) -> usize {
        self.keys.len()
    }

    /// Sorted positions of cell `c`'s points.
    pub(crate) fn cell_range(&self, c: usize) -> std::ops::Range<usize> {
        self.starts[c] as usize..self.starts[c + 1] as usize
    }

    /// Unpacked (shifted) coordinates of cell `c`.
    pub(crate) fn cell_coords(&self, c: usize) -> [i64; 3] {
        let k = self.keys[c];
        let m = AXIS_MAX as u64;
        [(k >> (2 * AXIS_BITS)) as i64, ((k >> AXIS_BITS) & m) as i64, (k & m) as i64]
    }

    /// Shifted cell coordinates of an arbitrary point, or `None` if it lies more than a
    /// cell outside the grid (then no grid point is within the radius of it).
    pub(crate) fn coords_of(&self, p: &[f64; 3]) -> Option<[i64; 3]> {
        let mut c = [0i64; 3];
        for a in 0..3 {
            let u = ((p[a] - self.origin[a]) / self.edge).floor() + 1.0;
            if !(-1.0..=(AXIS_MAX as f64) + 1.0).contains(&u) {
                return None;
            }
            c[a] = u as i64;
        }
        Some(c)
    }

    /// Sorted positions of the points in cells (x, y, z - 1 ..= z + 1), empty if (x, y)
    /// is off the grid.
    pub(crate) fn column(&self, x: i64, y: i64, z: i64) -> std::ops::Range<usize> {
        if !(0..=AXIS_MAX).contains(&x) || !(0..=AXIS_MAX).contains(&y) {
            return 0..0;
        }
        let lo = pack([x, y, (z - 1).clamp(0, AXIS_MAX)]);
        let hi = pack([x, y, (z + 1).clamp(0, AXIS_MAX)]);
        let a = self.keys.partition_point(|&k| k < lo);
        let b = a + self.keys[a..].partition_point(|&k| k <= hi);
        self.starts[a] as usize..self.starts[b] as usize
    }
}

/// Squared distance, summed in the order x, y, z: `(dx*dx + dy*dy) + dz*dz` with
/// `d = q - p`.  The kernels' only distance; symmetric in p and q bit for bit.
#[inline]
pub(crate) fn dist2(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    let dx = q[0] - p[0];
    let dy = q[1] - p[1];
    let dz = q[2] - p[2];
    dx * dx + dy * dy + dz * dz
}
