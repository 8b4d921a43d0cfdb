//! Fixed-radius neighbourhoods on a uniform grid (see [`crate::grid`]).
//!
//! Closed ball: q is a neighbour of p if `d2 <= radius * radius`, with `d2` the squared
//! distance summed in the order x, y, z (`(dx*dx + dy*dy) + dz*dz`, `d = q - p`, no fused
//! multiply-add).  A point is never its own neighbour; duplicates of it are.

use crate::error::{KernelError, Result};
use crate::grid::{check_points, check_radius, dist2, Grid};

/// The (dx, dy) columns of the forward half of the 3 x 3 stencil: with the own column's
/// later sorted positions these visit every unordered pair once.
const HALF_COLUMNS: [(i64, i64); 4] = [(1, -1), (1, 0), (1, 1), (0, 1)];

/// Number of other points within `radius` of every point (closed ball), in input order.
///
/// Each unordered pair is tested once (half stencil) and counted for both points.
pub fn radius_counts(input: &str, points: &[[f64; 3]], radius: f64) -> Result<Vec<u32>> {
    check_points(input, points)?;
    check_radius(radius)?;
    let grid = Grid::new(points, radius)?;
    let r2 = radius * radius;
    let mut sorted_counts = vec![0u32; points.len()];
    for c in 0..grid.n_cells() {
        let [x, y, z] = grid.cell_coords(c);
        let own = grid.column(x, y, z);
        let others = HALF_COLUMNS.map(|(dx, dy)| grid.column(x + dx, y + dy, z));
        for a in grid.cell_range(c) {
            let p = grid.sorted[a];
            let mut here = 0u32;
            // Branch-free: about half the candidates are hits, an unpredictable branch.
            for run in std::iter::once(a + 1..own.end).chain(others.iter().cloned()) {
                for (q, count) in grid.sorted[run.clone()].iter().zip(&mut sorted_counts[run]) {
                    let hit = u32::from(dist2(&p, q) <= r2);
                    here += hit;
                    *count += hit;
                }
            }
            sorted_counts[a] += here;
        }
    }
    let mut counts = vec![0u32; points.len()];
    for (pos, &i) in grid.order.iter().enumerate() {
        counts[i as usize] = sorted_counts[pos];
    }
    Ok(counts)
}

/// For every query point, the index of the nearest target point strictly within
/// `radius` (open ball, `d2 < radius * radius`: the semantics of SciPy's
/// `cKDTree.query(distance_upper_bound=radius)`), or `None`.  Equal distances go to the
/// smallest target index.
pub fn nearest_within(
    targets_input: &str,
    targets: &[[f64; 3]],
    queries_input: &str,
    queries: &[[f64; 3]],
    radius: f64,
) -> Result<Vec<Option<u32>>> {
    check_points(targets_input, targets)?;
    check_points(queries_input, queries)?;
    check_radius(radius)?;
    let grid = Grid::new(targets, radius)?;
    let r2 = radius * radius;
    let out = queries
        .iter()
        .map(|q| {
            let [x, y, z] = grid.coords_of(q)?;
            let mut best: Option<(f64, u32)> = None;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for b in grid.column(x + dx, y + dy, z) {
                        let d2 = dist2(q, &grid.sorted[b]);
                        let j = grid.order[b];
                        let better = match best {
                            None => d2 < r2,
                            Some((bd, bj)) => d2 < bd || (d2 == bd && j < bj),
                        };
                        if better {
                            best = Some((d2, j));
                        }
                    }
                }
            }
            best.map(|(_, j)| j)
        })
        .collect();
    Ok(out)
}

/// The closed-ball neighbour graph of a cloud in CSR form and the first and second
/// moments of every neighbourhood's offsets.
#[derive(Debug, Clone, PartialEq)]
pub struct RadiusGraph {
    /// Point i's neighbours are `indices[offsets[i]..offsets[i + 1]]` (length n + 1).
    pub offsets: Vec<usize>,
    /// Neighbour indices, self excluded, each row in grid order (not sorted by index).
    pub indices: Vec<u32>,
    /// Per point, `sum_j (p_j - p_i)` over its neighbours j.
    pub first: Vec<[f64; 3]>,
    /// Per point, `sum_j d_a d_b` with `d = p_j - p_i`, entries xx, xy, xz, yy, yz, zz.
    pub second: Vec<[f64; 6]>,
}

/// Neighbour graph and offset moments of `points` for `radius` (closed ball), one pass
/// over the full 27-cell stencil per point.
///
/// The moments are sums of offsets from the point itself, so they carry no cancellation
/// from the cloud's extent (a sum of products about a common centre would).
pub fn radius_graph(input: &str, points: &[[f64; 3]], radius: f64) -> Result<RadiusGraph> {
    check_points(input, points)?;
    check_radius(radius)?;
    let grid = Grid::new(points, radius)?;
    let r2 = radius * radius;
    let n = points.len();
    // The nine column runs of every occupied cell, found once per cell.
    let mut runs: Vec<[std::ops::Range<usize>; 9]> = Vec::with_capacity(grid.n_cells());
    for c in 0..grid.n_cells() {
        let [x, y, z] = grid.cell_coords(c);
        runs.push(std::array::from_fn(|k| grid.column(x + (k / 3) as i64 - 1, y + (k % 3) as i64 - 1, z)));
    }
    let mut cell_of_point = vec![0u32; n];
    for (pos, &i) in grid.order.iter().enumerate() {
        cell_of_point[i as usize] = grid.cell_of_sorted[pos];
    }
    let mut offsets = Vec::with_capacity(n + 1);
    offsets.push(0usize);
    let mut indices = Vec::new();
    let mut first = Vec::with_capacity(n);
    let mut second = Vec::with_capacity(n);
    let mut scratch: Vec<u32> = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let mut s1 = [0.0f64; 3];
        let mut s2 = [0.0f64; 6];
        // Candidates' indices are written branch-free (about half are hits, an
        // unpredictable branch) into a scratch row, then the hits' moments are summed.
        let row = &runs[cell_of_point[i] as usize];
        let candidates = row.iter().map(|r| r.len()).sum::<usize>();
        if scratch.len() < candidates {
            scratch.resize(candidates, 0);
        }
        let mut len = 0;
        for run in row {
            for (b, (q, &j)) in run.clone().zip(grid.sorted[run.clone()].iter().zip(&grid.order[run.clone()])) {
                scratch[len] = b as u32;
                len += usize::from((dist2(p, q) <= r2) & (j as usize != i));
            }
        }
        // Sorted positions: the hits' coordinates are read from the grid's contiguous copy.
        let hits = &scratch[..len];
        for &b in hits {
            let q = &grid.sorted[b as usize];
            let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
            s1[0] += d[0];
            s1[1] += d[1];
            s1[2] += d[2];
            s2[0] += d[0] * d[0];
            s2[1] += d[0] * d[1];
            s2[2] += d[0] * d[2];
            s2[3] += d[1] * d[1];
            s2[4] += d[1] * d[2];
            s2[5] += d[2] * d[2];
        }
        indices.extend(hits.iter().map(|&b| grid.order[b as usize]));
        offsets.push(indices.len());
        first.push(s1);
        second.push(s2);
    }
    Ok(RadiusGraph { offsets, indices, first, second })
}

/// The closed-ball neighbour counts and offset moments of every point, without the graph.
#[derive(Debug, Clone, PartialEq)]
pub struct RadiusMoments {
    /// Per point, the number of other points within the radius.
    pub counts: Vec<u32>,
    /// Per point, `sum_j (p_j - p_i)` over its neighbours j.
    pub first: Vec<[f64; 3]>,
    /// Per point, `sum_j d_a d_b` with `d = p_j - p_i`, entries xx, xy, xz, yy, yz, zz.
    pub second: Vec<[f64; 6]>,
}

/// What [`radius_graph`] gives less the graph itself, for normals (the faces of a view need
/// no neighbour lists): each unordered pair is tested once on the half stencil, as in
/// [`radius_counts`], and its offset `d = q - p` and products are added to both points
/// (`+d` to p, `-d` to q, the same products to both).  Half the distance tests and
/// products of the full-stencil graph, and no index lists.  The same neighbour sets as
/// [`radius_graph`] (the distance is symmetric bit for bit); the moments' sums run in
/// another order, so they agree with the graph's to rounding.
pub fn radius_moments(input: &str, points: &[[f64; 3]], radius: f64) -> Result<RadiusMoments> {
    check_points(input, points)?;
    check_radius(radius)?;
    let grid = Grid::new(points, radius)?;
    let r2 = radius * radius;
    let n = points.len();
    let mut counts = vec![0u32; n];
    let mut first = vec![[0.0f64; 3]; n];
    let mut second = vec![[0.0f64; 6]; n];
    for_each_pair(&grid, r2, |a, b, p, q| {
        let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
        let prod = [d[0] * d[0], d[0] * d[1], d[0] * d[2], d[1] * d[1], d[1] * d[2], d[2] * d[2]];
        counts[a] += 1;
        counts[b] += 1;
        for k in 0..3 {
            first[a][k] += d[k];
            first[b][k] -= d[k];
        }
        for k in 0..6 {
            second[a][k] += prod[k];
            second[b][k] += prod[k];
        }
    });
    // Sorted positions back to input order.
    let mut out = RadiusMoments { counts: vec![0; n], first: vec![[0.0; 3]; n], second: vec![[0.0; 6]; n] };
    for (pos, &i) in grid.order.iter().enumerate() {
        out.counts[i as usize] = counts[pos];
        out.first[i as usize] = first[pos];
        out.second[i as usize] = second[pos];
    }
    Ok(out)
}

/// Sums over every point's closed-ball neighbours (itself excluded) of per-point weights
/// (n, k) row-major, without the graph: each unordered pair is tested once on the half
/// stencil, as in [`radius_counts`], and adds each point's row to the other's.  The same
/// neighbour sets as [`radius_graph`]; the sums run in another order than [`csr_sums`]
/// over the graph, so they agree with them to rounding.
pub fn radius_sums(input: &str, points: &[[f64; 3]], radius: f64, weights: &[f64], k: usize) -> Result<Vec<f64>> {
    check_points(input, points)?;
    check_radius(radius)?;
    let n = points.len();
    if weights.len() != n * k {
        return Err(KernelError::InvalidInput {
            input: "weights".into(),
            problem: format!("has {} values: expected {n} rows (one per point) of {k}", weights.len()),
        });
    }
    if let Some(bad) = weights.iter().position(|w| !w.is_finite()) {
        return Err(KernelError::InvalidInput {
            input: "weights".into(),
            problem: format!("row {}, column {} is not finite: weights must be finite", bad / k.max(1), bad % k.max(1)),
        });
    }
    let grid = Grid::new(points, radius)?;
    let r2 = radius * radius;
    // Weights in sorted order, so both rows of a pair are near each other in memory.
    let mut w = vec![0.0f64; n * k];
    for (pos, &i) in grid.order.iter().enumerate() {
        w[pos * k..(pos + 1) * k].copy_from_slice(&weights[i as usize * k..(i as usize + 1) * k]);
    }
    let mut sums = vec![0.0f64; n * k];
    // A fixed row width keeps the loop over columns unrolled (as in csr_sums).
    macro_rules! fixed {
        ($($w:literal)*) => {
            match k {
                $($w => pair_sums_fixed::<$w>(&grid, r2, &w, &mut sums),)*
                _ => pair_sums_any(&grid, r2, &w, k, &mut sums),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
    let mut out = vec![0.0f64; n * k];
    for (pos, &i) in grid.order.iter().enumerate() {
        out[i as usize * k..(i as usize + 1) * k].copy_from_slice(&sums[pos * k..(pos + 1) * k]);
    }
    Ok(out)
}

/// Calls `hit(a, b, p_a, p_b)` for every unordered pair of sorted positions `a < b` within the
/// radius (closed ball, `dist2 <= r2`), once: the own column's later points and the
/// forward half of the 3 x 3 columns (their cells come later in key order, so `b > a`).
fn for_each_pair(grid: &Grid, r2: f64, mut hit: impl FnMut(usize, usize, &[f64; 3], &[f64; 3])) {
    for c in 0..grid.n_cells() {
        let [x, y, z] = grid.cell_coords(c);
        let own = grid.column(x, y, z);
        let others = HALF_COLUMNS.map(|(dx, dy)| grid.column(x + dx, y + dy, z));
        for a in grid.cell_range(c) {
            let p = grid.sorted[a];
            for run in std::iter::once(a + 1..own.end).chain(others.iter().cloned()) {
                for b in run {
                    let q = &grid.sorted[b];
                    if dist2(&p, q) <= r2 {
                        hit(a, b, &p, q);
                    }
                }
            }
        }
    }
}

fn pair_sums_fixed<const K: usize>(grid: &Grid, r2: f64, w: &[f64], sums: &mut [f64]) {
    let (w, _) = w.as_chunks::<K>();
    let (s, _) = sums.as_chunks_mut::<K>();
    for_each_pair(grid, r2, |a, b, _, _| {
        for col in 0..K {
            s[a][col] += w[b][col];
            s[b][col] += w[a][col];
        }
    });
}

fn pair_sums_any(grid: &Grid, r2: f64, w: &[f64], k: usize, sums: &mut [f64]) {
    for_each_pair(grid, r2, |a, b, _, _| {
        for col in 0..k {
            sums[a * k + col] += w[b * k + col];
            sums[b * k + col] += w[a * k + col];
        }
    });
}

/// Sums over every point's neighbours of per-point weights: `out[i] = sum over j in row i
/// of weights[j]`, for a CSR graph of n rows (`offsets` n + 1, `indices`) and `weights`
/// row-major (n, k).  Rows are summed in their stored order.
pub fn csr_sums(offsets: &[usize], indices: &[u32], weights: &[f64], k: usize) -> Result<Vec<f64>> {
    if offsets.is_empty() {
        return Err(KernelError::InvalidInput {
            input: "offsets".into(),
            problem: "is empty: a CSR graph of n points has n + 1 offsets, starting at 0".into(),
        });
    }
    let n = offsets.len() - 1;
    if offsets[0] != 0 || offsets[n] != indices.len() || offsets.windows(2).any(|w| w[0] > w[1]) {
        return Err(KernelError::InvalidInput {
            input: "offsets".into(),
            problem: format!(
                "must increase from 0 to len(indices) = {}; pass the offsets of the same graph as the indices",
                indices.len()
            ),
        });
    }
    if let Some(bad) = indices.iter().find(|&&j| j as usize >= n) {
        return Err(KernelError::InvalidInput {
            input: "indices".into(),
            problem: format!("holds {bad}, outside the graph's {n} points"),
        });
    }
    if weights.len() != n * k {
        return Err(KernelError::InvalidInput {
            input: "weights".into(),
            problem: format!("has {} values: expected {n} rows (one per point) of {k}", weights.len()),
        });
    }
    let mut out = vec![0.0f64; n * k];
    // A fixed row width keeps the accumulators in registers: about 2x faster at 14 columns
    // than a loop over k.  Same order of additions either way.
    macro_rules! fixed {
        ($($w:literal)*) => {
            match k {
                $($w => sums_fixed::<$w>(offsets, indices, weights, &mut out),)*
                _ => sums_any(offsets, indices, weights, k, &mut out),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
    Ok(out)
}

fn sums_fixed<const K: usize>(offsets: &[usize], indices: &[u32], weights: &[f64], out: &mut [f64]) {
    let (w, _) = weights.as_chunks::<K>();
    let (o, _) = out.as_chunks_mut::<K>();
    for (i, acc_out) in o.iter_mut().enumerate() {
        let mut acc = [0.0f64; K];
        for &j in &indices[offsets[i]..offsets[i + 1]] {
            let row = &w[j as usize];
            for c in 0..K {
                acc[c] += row[c];
            }
        }
        *acc_out = acc;
    }
}

fn sums_any(offsets: &[usize], indices: &[u32], weights: &[f64], k: usize, out: &mut [f64]) {
    if k == 0 {
        return;
    }
    for (i, acc) in out.chunks_exact_mut(k).enumerate() {
        for &j in &indices[offsets[i]..offsets[i + 1]] {
            let w = &weights[j as usize * k..(j as usize + 1) * k];
            for (s, &v) in acc.iter_mut().zip(w) {
                *s += v;
            }
        }
    }
}
