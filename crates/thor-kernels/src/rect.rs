//! The exact minimum-area enclosing rectangle of 2-D points (view normalization's
//! fine-tuning, paper Sec. IV-A).
//!
//! A minimum-area enclosing rectangle has a side on an edge of the convex hull (Freeman &
//! Shapira 1975), so every hull edge direction is tried.  The hull is Andrew's monotone
//! chain (collinear points dropped, counter-clockwise from the lowest-x point); each edge's
//! rectangle is the range of the hull vertices' projections on the edge and on its normal,
//! found by rotating calipers, with the first minimum kept.  O(n log n) for n points: a
//! hostile input of a million points on a circle costs what sorting them costs.

use crate::error::{KernelError, Result};

/// The rectangle: `axis` the unit direction of the longer side (`axis[0] >= 0`, `(0, 1)` if
/// vertical) and `sides` = (longer, shorter).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rectangle {
    /// Unit direction of the longer side.
    pub axis: [f64; 2],
    /// Side lengths, longer first.
    pub sides: [f64; 2],
}

/// (area, width along u, height along n, u, n) of one edge's rectangle.
type Candidate = (f64, f64, f64, [f64; 2], [f64; 2]);

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Convex-hull vertices of `points`, counter-clockwise, collinear points dropped.
pub fn convex_hull_2d(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p: Vec<[f64; 2]> = points.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    // Pop while the last turn is not strictly left, never below `floor` points.
    let push = |hull: &mut Vec<[f64; 2]>, q: [f64; 2], floor: usize| {
        while hull.len() >= floor && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
            hull.pop();
        }
        hull.push(q);
    };
    for &q in &p {
        push(&mut hull, q, 2); // lower chain, left to right
    }
    let floor = hull.len() + 1; // the upper chain never pops into the lower one
    for &q in p.iter().rev().skip(1) {
        push(&mut hull, q, floor);
    }
    hull.pop(); // the first point, reached again
    hull
}

/// The minimum-area enclosing rectangle of `points` (finite).  Refuses fewer than three
/// non-collinear points.
pub fn min_area_rectangle(points: &[[f64; 2]]) -> Result<Rectangle> {
    if let Some((row, p)) = points.iter().enumerate().find(|(_, p)| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(KernelError::InvalidInput {
            input: "points".into(),
            problem: format!("row {row} = {p:?} is not finite: drop such rows first"),
        });
    }
    let v = convex_hull_2d(points);
    if v.len() < 3 {
        return Err(KernelError::Degenerate {
            input: "points".into(),
            problem: format!(
                "the 2-D projection of {} points is degenerate (collinear): a rectangle needs points off one line",
                points.len()
            ),
        });
    }
    // Rotating calipers: for edge k (direction u, inward normal n) the vertices of largest
    // u-projection, smallest u-projection and largest n-projection move forward around the
    // counter-clockwise hull as k does, so each pointer makes one turn in all: O(h).
    let h = v.len();
    let dot = |a: [f64; 2], b: [f64; 2]| a[0] * b[0] + a[1] * b[1];
    let advance = |at: &mut usize, key: &dyn Fn([f64; 2]) -> f64| {
        for _ in 0..h {
            let next = (*at + 1) % h;
            if key(v[next]) >= key(v[*at]) {
                *at = next;
            } else {
                break;
            }
        }
    };
    let (mut right, mut left, mut top) = (0usize, 0usize, 0usize);
    let mut first = true;
    let mut best: Option<Candidate> = None;
    for k in 0..h {
        let (a, b) = (v[k], v[(k + 1) % h]);
        let e = [b[0] - a[0], b[1] - a[1]];
        let len = e[0].hypot(e[1]);
        if len <= 0.0 || len.is_nan() {
            continue;
        }
        let u = [e[0] / len, e[1] / len];
        let n = [-u[1], u[0]];
        if first {
            // Start every pointer at its extreme by a full scan, then only advance.
            for (j, &q) in v.iter().enumerate() {
                if dot(u, q) > dot(u, v[right]) {
                    right = j;
                }
                if dot(u, q) < dot(u, v[left]) {
                    left = j;
                }
                if dot(n, q) > dot(n, v[top]) {
                    top = j;
                }
            }
            first = false;
        }
        advance(&mut right, &|q| dot(u, q));
        advance(&mut top, &|q| dot(n, q));
        advance(&mut left, &|q| -dot(u, q));
        let w = dot(u, v[right]) - dot(u, v[left]);
        let ht = dot(n, v[top]) - dot(n, a).min(dot(n, b));
        let area = w * ht;
        if best.is_none_or(|(a0, ..)| area < a0) {
            best = Some((area, w, ht, u, n));
        }
    }
    let (_, w, h, u, n) = best.expect("a hull of >= 3 distinct vertices has an edge");
    let mut axis = if w >= h { u } else { n };
    if axis[0] < 0.0 || (axis[0] == 0.0 && axis[1] < 0.0) {
        axis = [-axis[0], -axis[1]];
    }
    Ok(Rectangle { axis, sides: [w.max(h), w.min(h)] })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn an_axis_aligned_box_is_its_own_rectangle() {
        let pts = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0], [1.0, 0.5], [1.0, 0.0]];
        let r = min_area_rectangle(&pts).unwrap();
        assert_eq!(r.sides, [2.0, 1.0]);
        assert_eq!(r.axis, [1.0, 0.0]);
        assert_eq!(convex_hull_2d(&pts).len(), 4, "collinear (1, 0) and interior (1, 0.5) are dropped");
    }

    #[test]
    fn degenerate_and_bad_input_is_refused() {
        assert!(min_area_rectangle(&[]).is_err());
        assert!(matches!(
            min_area_rectangle(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]),
            Err(KernelError::Degenerate { .. })
        ));
        assert!(min_area_rectangle(&[[1.0, 1.0]; 5]).is_err());
        assert!(min_area_rectangle(&[[0.0, 0.0], [1.0, 0.0], [0.0, f64::NAN]]).is_err());
    }

    fn area_along(points: &[[f64; 2]], theta: f64) -> f64 {
        let (c, s) = (theta.cos(), theta.sin());
        let (mut a, mut b, mut d, mut e) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for p in points {
            let (x, y) = (c * p[0] + s * p[1], -s * p[0] + c * p[1]);
            a = a.min(x);
            b = b.max(x);
            d = d.min(y);
            e = e.max(y);
        }
        (b - a) * (e - d)
    }

    proptest! {
        /// The rectangle encloses every point, and no rotation in a fine sweep gives a
        /// smaller axis-aligned box.
        #[test]
        fn encloses_and_is_minimal(pts in prop::collection::vec(prop::array::uniform2(-5.0f64..5.0), 3..60)) {
            prop_assume!(convex_hull_2d(&pts).len() >= 3);
            let r = min_area_rectangle(&pts).unwrap();
            let area = r.sides[0] * r.sides[1];
            let theta = r.axis[1].atan2(r.axis[0]);
            let scale = 1e-9 * (1.0 + area);
            prop_assert!((area_along(&pts, theta) - area).abs() <= scale);
            for k in 0..720 {
                let t = k as f64 * std::f64::consts::PI / 720.0;
                prop_assert!(area_along(&pts, t) >= area - scale);
            }
            prop_assert!(r.axis[0] >= 0.0 && ((r.axis[0].hypot(r.axis[1])) - 1.0).abs() < 1e-12);
        }

        /// Every input point is inside (or on) the counter-clockwise hull.
        #[test]
        fn hull_contains_every_point(pts in prop::collection::vec(prop::array::uniform2(-5.0f64..5.0), 3..60)) {
            let h = convex_hull_2d(&pts);
            prop_assume!(h.len() >= 3);
            for k in 0..h.len() {
                let (a, b) = (h[k], h[(k + 1) % h.len()]);
                prop_assert!(cross(h[(k + 2) % h.len()], a, b) > 0.0 || h.len() == 3);
                for &p in &pts {
                    prop_assert!(cross(a, b, p) >= -1e-9);
                }
            }
        }
    }
}
