//! Properties of the neighbourhood and voxel kernels against brute-force O(n^2) / direct
//! implementations, and every class of bad input.

use proptest::prelude::*;
use thor_kernels::{
    csr_sums, nearest_within, radius_counts, radius_graph, radius_moments, radius_sums, sym3_eigen, voxel_downsample,
    KernelError, MAX_CELLS_PER_AXIS,
};

fn d2(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    let (dx, dy, dz) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
    dx * dx + dy * dy + dz * dz
}

fn brute_neighbours(points: &[[f64; 3]], r: f64) -> Vec<Vec<u32>> {
    (0..points.len())
        .map(|i| {
            (0..points.len()).filter(|&j| j != i && d2(&points[i], &points[j]) <= r * r).map(|j| j as u32).collect()
        })
        .collect()
}

/// First and second moments of the offsets `p_j - p_i` over the neighbours `nb` of point i.
fn brute_moments(points: &[[f64; 3]], i: usize, nb: &[u32]) -> ([f64; 3], [f64; 6]) {
    let p = points[i];
    let mut s1 = [0.0; 3];
    let mut s2 = [0.0; 6];
    for &j in nb {
        let q = points[j as usize];
        let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
        for a in 0..3 {
            s1[a] += d[a];
        }
        for (k, (a, b)) in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)].into_iter().enumerate() {
            s2[k] += d[a] * d[b];
        }
    }
    (s1, s2)
}

/// Clouds on a coarse lattice (many exact ties at distance r and duplicates) or continuous.
fn cloud() -> impl Strategy<Value = Vec<[f64; 3]>> {
    let lattice = prop::collection::vec(prop::array::uniform3(-6i32..6), 0..120)
        .prop_map(|v| v.into_iter().map(|c| c.map(|x| f64::from(x) * 0.25)).collect());
    let continuous = prop::collection::vec(prop::array::uniform3(-1.5f64..1.5), 0..150);
    prop_oneof![lattice, continuous]
}

fn radius() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.25), Just(0.5), 0.05f64..1.0]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn counts_match_brute_force(points in cloud(), r in radius()) {
        let counts = radius_counts("points", &points, r).unwrap();
        let brute: Vec<u32> = brute_neighbours(&points, r).iter().map(|v| v.len() as u32).collect();
        prop_assert_eq!(counts, brute);
    }

    #[test]
    fn pair_sums_match_brute_force(points in cloud(), r in radius(), k in 1usize..4) {
        let w: Vec<f64> = (0..points.len() * k).map(|i| (i % 7) as f64 - 3.0).collect();
        let got = radius_sums("points", &points, r, &w, k).unwrap();
        for (i, nb) in brute_neighbours(&points, r).iter().enumerate() {
            for col in 0..k {
                let want: f64 = nb.iter().map(|&j| w[j as usize * k + col]).sum();
                prop_assert!((got[i * k + col] - want).abs() <= 1e-12 * (nb.len() as f64 + 1.0) * 3.0);
            }
        }
    }

    #[test]
    fn moments_match_brute_force(points in cloud(), r in radius()) {
        let m = radius_moments("points", &points, r).unwrap();
        let brute = brute_neighbours(&points, r);
        for (i, want) in brute.iter().enumerate() {
            prop_assert_eq!(m.counts[i] as usize, want.len());
            let (s1, s2) = brute_moments(&points, i, want);
            let tol = 1e-12 * (want.len() as f64 + 1.0) * r * r;
            for (got, want) in m.first[i].iter().zip(&s1).chain(m.second[i].iter().zip(&s2)) {
                prop_assert!((got - want).abs() <= tol, "{got} vs {want}");
            }
        }
    }

    #[test]
    fn graph_matches_brute_force(points in cloud(), r in radius()) {
        let g = radius_graph("points", &points, r).unwrap();
        let brute = brute_neighbours(&points, r);
        prop_assert_eq!(g.offsets.len(), points.len() + 1);
        for (i, want) in brute.iter().enumerate() {
            let mut row = g.indices[g.offsets[i]..g.offsets[i + 1]].to_vec();
            row.sort_unstable();
            prop_assert_eq!(&row, want);
            let (s1, s2) = brute_moments(&points, i, want);
            let tol = 1e-12 * (want.len() as f64 + 1.0) * r * r;
            for (got, want) in g.first[i].iter().zip(&s1).chain(g.second[i].iter().zip(&s2)) {
                prop_assert!((got - want).abs() <= tol, "{got} vs {want}");
            }
        }
    }

    #[test]
    fn nearest_matches_brute_force(targets in cloud(), queries in cloud(), r in radius()) {
        let got = nearest_within("targets", &targets, "queries", &queries, r).unwrap();
        for (q, g) in queries.iter().zip(&got) {
            // Open ball, smallest distance, then smallest index.
            let want = targets
                .iter()
                .enumerate()
                .map(|(j, t)| (d2(q, t), j as u32))
                .filter(|&(d, _)| d < r * r)
                .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
                .map(|(_, j)| j);
            prop_assert_eq!(*g, want);
        }
    }

    #[test]
    fn csr_sums_match_direct_sums(points in cloud(), r in radius(), k in 1usize..4) {
        let g = radius_graph("points", &points, r).unwrap();
        let w: Vec<f64> = (0..points.len() * k).map(|v| (v as f64 * 0.37).sin()).collect();
        let s = csr_sums(&g.offsets, &g.indices, &w, k).unwrap();
        for i in 0..points.len() {
            for c in 0..k {
                let want: f64 = g.indices[g.offsets[i]..g.offsets[i + 1]].iter().map(|&j| w[j as usize * k + c]).sum();
                prop_assert_eq!(s[i * k + c], want);
            }
        }
    }

    #[test]
    fn voxels_are_centroids_in_lexicographic_order(points in cloud(), v in prop_oneof![Just(0.25), 0.01f64..0.7]) {
        let flags: Vec<bool> = (0..points.len()).map(|i| i % 5 == 0).collect();
        let colors: Vec<[f64; 3]> = points.iter().map(|p| [p[0].abs(), 0.5, p[2]]).collect();
        let out = voxel_downsample("points", &points, v, Some(&flags), Some(&colors)).unwrap();
        if points.is_empty() {
            prop_assert!(out.points.is_empty());
            return Ok(());
        }
        let lo = [0, 1, 2].map(|a| points.iter().map(|p| p[a]).fold(f64::INFINITY, f64::min) - 0.5 * v);
        let cell = |p: &[f64; 3]| [0, 1, 2].map(|a| ((p[a] - lo[a]) / v) as i64);
        let mut cells: Vec<[i64; 3]> = points.iter().map(cell).collect();
        cells.sort_unstable();
        cells.dedup();
        prop_assert_eq!(out.points.len(), cells.len());
        let out_colors = out.colors.unwrap();
        for (m, c) in cells.iter().enumerate() {
            let members: Vec<usize> = (0..points.len()).filter(|&i| cell(&points[i]) == *c).collect();
            let n = members.len() as f64;
            for a in 0..3 {
                let s = members.iter().fold(0.0, |s, &i| s + points[i][a]);
                prop_assert_eq!(out.points[m][a], s / n);
                let sc = members.iter().fold(0.0, |s, &i| s + colors[i][a]);
                prop_assert_eq!(out_colors[m][a], sc / n);
            }
            prop_assert_eq!(out.flags[m], members.iter().any(|&i| flags[i]));
        }
    }
}

#[test]
fn empty_and_single_point_clouds() {
    assert!(radius_counts("p", &[], 1.0).unwrap().is_empty());
    assert_eq!(radius_counts("p", &[[1.0, 2.0, 3.0]], 1.0).unwrap(), vec![0]);
    let g = radius_graph("p", &[], 1.0).unwrap();
    assert_eq!((g.offsets, g.indices.len()), (vec![0], 0));
    assert_eq!(nearest_within("t", &[], "q", &[[0.0; 3]], 1.0).unwrap(), vec![None]);
    assert!(csr_sums(&[0], &[], &[], 3).unwrap().is_empty());
    assert!(voxel_downsample("p", &[], 0.1, None, None).unwrap().points.is_empty());
}

#[test]
fn closed_ball_counts_a_point_exactly_at_the_radius_and_duplicates() {
    let pts = [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]];
    assert_eq!(radius_counts("p", &pts, 0.5).unwrap(), vec![2, 2, 2]);
    // The transfer's ball is open: a target exactly at the radius is not taken; of two
    // duplicates the smaller index is.
    assert_eq!(nearest_within("t", &pts, "q", &[[1.0, 0.0, 0.0], [0.1, 0.0, 0.0]], 0.5).unwrap(), vec![None, Some(0)]);
}

#[test]
fn a_cloud_spanning_a_million_radii_is_cheap_and_too_many_cells_are_refused() {
    let far = [[0.0, 0.0, 0.0], [1.0e6, 0.0, 0.0], [1.0e6 + 0.5, 0.0, 0.0]];
    assert_eq!(radius_counts("p", &far, 1.0).unwrap(), vec![0, 1, 1]);
    let huge = [[0.0, 0.0, 0.0], [MAX_CELLS_PER_AXIS * 2.0, 0.0, 0.0]];
    for err in [
        radius_counts("p", &huge, 1.0).unwrap_err(),
        radius_graph("p", &huge, 1.0).unwrap_err(),
        nearest_within("t", &huge, "q", &[[0.0; 3]], 1.0).unwrap_err(),
    ] {
        assert!(matches!(err, KernelError::InvalidParameter { name: "radius", .. }), "{err}");
        assert!(err.to_string().contains("use a larger radius"), "{err}");
    }
    let e = voxel_downsample("cloud", &[[0.0; 3], [1e300, 1e300, 1e300]], 1e-300, None, None).unwrap_err();
    assert!(matches!(e, KernelError::InvalidParameter { name: "voxel_size", .. }), "{e}");
}

#[test]
fn non_finite_points_and_bad_parameters_are_refused() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let pts = [[0.0, 0.0, 0.0], [0.0, bad, 0.0]];
        let e = radius_counts("cloud", &pts, 1.0).unwrap_err();
        assert!(e.to_string().starts_with("cloud: point 1"), "{e}");
        assert!(matches!(radius_graph("cloud", &pts, 1.0), Err(KernelError::InvalidInput { .. })));
        assert!(matches!(nearest_within("t", &pts, "q", &[], 1.0), Err(KernelError::InvalidInput { .. })));
        assert!(
            matches!(nearest_within("t", &[], "q", &pts, 1.0), Err(KernelError::InvalidInput { input, .. }) if input == "q")
        );
        assert!(matches!(voxel_downsample("c", &pts, 1.0, None, None), Err(KernelError::InvalidInput { .. })));
        for r in [bad, 0.0, -1.0] {
            assert!(matches!(radius_counts("c", &[], r), Err(KernelError::InvalidParameter { name: "radius", .. })));
            assert!(matches!(
                voxel_downsample("c", &[], r, None, None),
                Err(KernelError::InvalidParameter { name: "voxel_size", .. })
            ));
        }
    }
}

#[test]
fn malformed_csr_and_mismatched_lengths_are_refused() {
    let input_of = |e: KernelError| match e {
        KernelError::InvalidInput { input, .. } => input,
        other => panic!("{other}"),
    };
    assert_eq!(input_of(csr_sums(&[], &[], &[], 1).unwrap_err()), "offsets");
    assert_eq!(input_of(csr_sums(&[0, 2, 1], &[0], &[0.0, 0.0], 1).unwrap_err()), "offsets");
    assert_eq!(input_of(csr_sums(&[0, 1], &[1], &[0.0], 1).unwrap_err()), "indices");
    assert_eq!(input_of(csr_sums(&[0, 1], &[0], &[0.0, 1.0], 1).unwrap_err()), "weights");
    let pts = [[0.0; 3], [1.0; 3]];
    assert_eq!(input_of(voxel_downsample("p", &pts, 0.1, Some(&[true]), None).unwrap_err()), "boundary");
    assert_eq!(input_of(voxel_downsample("p", &pts, 0.1, None, Some(&[[0.0; 3]])).unwrap_err()), "colors");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    /// Against the defining properties: ascending, trace preserved, A v = lambda_min v.
    #[test]
    fn sym3_eigen_is_an_eigen_decomposition(m in prop::array::uniform9(-3.0f64..3.0), kind in 0u8..3) {
        // A = M M^T (positive semi-definite, as a covariance), rank 1, or isotropic.
        let row = |i: usize| [m[3 * i], m[3 * i + 1], m[3 * i + 2]];
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let a: [[f64; 3]; 3] = match kind {
            0 => std::array::from_fn(|i| std::array::from_fn(|j| dot(row(i), row(j)))),
            1 => std::array::from_fn(|i| std::array::from_fn(|j| m[i] * m[j])),
            _ => std::array::from_fn(|i| std::array::from_fn(|j| if i == j { m[0].abs() } else { 0.0 })),
        };
        let c6 = [a[0][0], a[0][1], a[0][2], a[1][1], a[1][2], a[2][2]];
        let (vals, vecs) = sym3_eigen("cov6", &[c6]).unwrap();
        let (lam, v) = (vals[0], vecs[0]);
        let scale = c6.iter().fold(1e-300f64, |s, x| s.max(x.abs()));
        prop_assert!(lam[0] <= lam[1] && lam[1] <= lam[2]);
        prop_assert!((lam[0] + lam[1] + lam[2] - (a[0][0] + a[1][1] + a[2][2])).abs() <= 1e-12 * scale);
        if lam[1] - lam[0] > 1e-3 * scale {
            let av: [f64; 3] = std::array::from_fn(|i| dot(a[i], v));
            let res = (0..3).map(|i| (av[i] - lam[0] * v[i]).abs()).fold(0.0, f64::max);
            prop_assert!(res <= 1e-6 * scale, "residual {res}");
            prop_assert!((dot(v, v) - 1.0).abs() <= 1e-12);
        }
    }
}

#[test]
fn sym3_eigen_of_zero_and_non_finite_matrices() {
    let (vals, vecs) = sym3_eigen("cov6", &[[0.0; 6]]).unwrap();
    assert_eq!(vals[0], [0.0; 3]);
    assert!(vecs[0].iter().all(|v| v.is_nan()));
    let e = sym3_eigen("cov6", &[[0.0; 6], [1.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]]).unwrap_err();
    assert!(e.to_string().starts_with("cov6: matrix 1"), "{e}");
}
