//! `frame::extract_instances` / `frame::occlusion_boundary` against a straightforward
//! per-pixel reference (the rule as the module docs state it), and their refusals.

use proptest::prelude::*;
use thor_kernels::frame::{
    extract_instances, gather_colors, occlusion_boundary, DepthParams, DepthSample, Frame, Instance, Pinhole,
};
use thor_kernels::KernelError;

fn metres<D: DepthSample>(raw: D, p: &DepthParams) -> f64 {
    let m = raw.to_f64() * p.unit;
    if m > 0.0 && m >= p.min && m <= p.max {
        m
    } else {
        f64::NAN
    }
}

/// The rule pixel by pixel: border, or a 4-neighbour of another non-background label whose
/// valid depth is nearer by more than the margin.
fn reference_boundary<D: DepthSample, L: Copy + Ord>(fr: &Frame<'_, D, L>, bg: &[L], p: &DepthParams) -> Vec<bool> {
    let (h, w) = (fr.height, fr.width);
    let mut out = vec![false; h * w];
    for r in 0..h {
        for c in 0..w {
            let own = fr.labels[r * w + c];
            if bg.contains(&own) {
                continue;
            }
            if r == 0 || c == 0 || r == h - 1 || c == w - 1 {
                out[r * w + c] = true;
                continue;
            }
            let z = metres(fr.depth[r * w + c], p);
            for (rr, cc) in [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)] {
                let other = fr.labels[rr * w + cc];
                if other != own && !bg.contains(&other) && metres(fr.depth[rr * w + cc], p) < z - p.margin {
                    out[r * w + c] = true;
                }
            }
        }
    }
    out
}

fn reference_extract<D: DepthSample, L: Copy + Ord>(
    fr: &Frame<'_, D, L>,
    bg: &[L],
    cam: &Pinhole,
    p: &DepthParams,
) -> Vec<Instance<L>> {
    let boundary = reference_boundary(fr, bg, p);
    let mut ids: Vec<L> = fr.labels.iter().copied().filter(|l| !bg.contains(l)).collect();
    ids.sort();
    ids.dedup();
    ids.into_iter()
        .map(|id| {
            let mut inst = Instance { id, n_pixels: 0, points: vec![], boundary: vec![], pixels: vec![] };
            for (idx, &l) in fr.labels.iter().enumerate() {
                if l != id {
                    continue;
                }
                inst.n_pixels += 1;
                let z = metres(fr.depth[idx], p);
                if !z.is_finite() {
                    continue;
                }
                let (r, c) = (idx / fr.width, idx % fr.width);
                let x = (c as f64 - cam.cx) / cam.fx * z;
                let y = (r as f64 - cam.cy) / cam.fy * z;
                inst.points.extend([x, y, z]);
                inst.boundary.push(boundary[idx]);
                inst.pixels.push(idx as i64);
            }
            inst
        })
        .collect()
}

/// Bitwise equality of two instance lists (points compared by their bits).
fn assert_same<L: PartialEq + std::fmt::Debug>(got: &[Instance<L>], want: &[Instance<L>]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert_eq!((&g.id, g.n_pixels, &g.boundary, &g.pixels), (&w.id, w.n_pixels, &w.boundary, &w.pixels));
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&g.points), bits(&w.points));
    }
}

fn params_strategy() -> impl Strategy<Value = DepthParams> {
    (
        prop::sample::select(vec![0.001, 1.0, 1e-4]),
        prop::sample::select(vec![(0.26, 2.5), (0.0, f64::INFINITY), (0.5, 1.0)]),
        prop::sample::select(vec![0.0, 0.05, 0.5]),
    )
        .prop_map(|(unit, (min, max), margin)| DepthParams { unit, min, max, margin })
}

fn camera_strategy(h: usize, w: usize) -> impl Strategy<Value = Pinhole> {
    (1.0..1e4f64, 1.0..1e4f64, -50.0..(w as f64 + 50.0), -50.0..(h as f64 + 50.0))
        .prop_map(|(fx, fy, cx, cy)| Pinhole { fx, fy, cx, cy })
}

/// (height, width, u16 depth, u8 labels): labels from a pool of 0..=4 and 255, depths with
/// zeros and values outside the usual range.
fn u16_frames() -> impl Strategy<Value = (usize, usize, Vec<u16>, Vec<u8>)> {
    (1usize..10, 1usize..10).prop_flat_map(|(h, w)| {
        let n = h * w;
        let depth = prop::collection::vec(prop_oneof![Just(0u16), Just(u16::MAX), 0u16..3000], n);
        let labels = prop::collection::vec(prop_oneof![0u8..5, Just(255u8)], n);
        (Just(h), Just(w), depth, labels)
    })
}

/// (height, width, f64 depth, i64 labels): NaN, +-inf, negative and zero depths, negative
/// and extreme labels.
fn f64_frames() -> impl Strategy<Value = (usize, usize, Vec<f64>, Vec<i64>)> {
    (1usize..10, 1usize..10).prop_flat_map(|(h, w)| {
        let n = h * w;
        let depth = prop::collection::vec(
            prop_oneof![
                Just(0.0),
                Just(-1.0),
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(f64::NEG_INFINITY),
                0.0..3.0f64,
                0.0..3000.0f64,
            ],
            n,
        );
        let labels = prop::collection::vec(prop_oneof![-2i64..3, Just(i64::MIN), Just(i64::MAX)], n);
        (Just(h), Just(w), depth, labels)
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn u16_depth_u8_labels_match_reference(
        (h, w, depth, labels) in u16_frames(),
        params in params_strategy(),
        cam in camera_strategy(9, 9),
        bg in prop::sample::select(vec![vec![0u8], vec![], vec![0, 255], vec![3]]),
    ) {
        let fr = Frame { depth: &depth, labels: &labels, height: h, width: w };
        let got = extract_instances(&fr, &bg, &cam, &params).unwrap();
        assert_same(&got, &reference_extract(&fr, &bg, &cam, &params));
        prop_assert_eq!(occlusion_boundary(&fr, &bg, &params).unwrap(), reference_boundary(&fr, &bg, &params));
    }

    #[test]
    fn f64_depth_i64_labels_match_reference(
        (h, w, depth, labels) in f64_frames(),
        params in params_strategy(),
        cam in camera_strategy(9, 9),
        bg in prop::sample::select(vec![vec![0i64], vec![], vec![-1, i64::MIN]]),
    ) {
        let fr = Frame { depth: &depth, labels: &labels, height: h, width: w };
        let got = extract_instances(&fr, &bg, &cam, &params).unwrap();
        assert_same(&got, &reference_extract(&fr, &bg, &cam, &params));
        prop_assert_eq!(occlusion_boundary(&fr, &bg, &params).unwrap(), reference_boundary(&fr, &bg, &params));
    }

    /// Long runs: rectangles on a background, wider than the 16-label chunks of the run scan.
    #[test]
    fn rectangles_match_reference(
        h in 1usize..40,
        w in 1usize..80,
        rects in prop::collection::vec((0usize..40, 0usize..80, 1usize..40, 1usize..80, 300u16..1400), 0..6),
    ) {
        let mut labels = vec![0u16; h * w];
        let mut depth = vec![1500u16; h * w];
        for (k, &(r0, c0, dh, dw, z)) in rects.iter().enumerate() {
            for r in r0.min(h)..(r0 + dh).min(h) {
                for c in c0.min(w)..(c0 + dw).min(w) {
                    if depth[r * w + c] > z {
                        depth[r * w + c] = z + ((r * 7 + c * 13) % 40) as u16;
                        labels[r * w + c] = k as u16 + 1;
                    }
                }
            }
        }
        let (cam, params) = (Pinhole { fx: 500.0, fy: 510.0, cx: 20.5, cy: 10.25 }, DepthParams {
            unit: 0.001, min: 0.26, max: 2.5, margin: 0.01,
        });
        let fr = Frame { depth: &depth, labels: &labels, height: h, width: w };
        let got = extract_instances(&fr, &[0], &cam, &params).unwrap();
        assert_same(&got, &reference_extract(&fr, &[0], &cam, &params));
        prop_assert_eq!(occlusion_boundary(&fr, &[0], &params).unwrap(), reference_boundary(&fr, &[0], &params));
    }
}

const CAM: Pinhole = Pinhole { fx: 500.0, fy: 500.0, cx: 1.0, cy: 1.0 };
const PARAMS: DepthParams = DepthParams { unit: 0.001, min: 0.26, max: 2.5, margin: 0.0 };

fn input_error(e: KernelError) -> (String, String) {
    match e {
        KernelError::InvalidInput { input, problem } => (input, problem),
        other => panic!("expected InvalidInput, got {other:?}"),
    }
}

#[test]
fn malformed_frames_are_refused() {
    let (depth, labels) = (vec![800u16; 6], vec![1u8; 6]);
    let cases = [
        (Frame { depth: &depth[..], labels: &labels[..], height: 0, width: 6 }, "frame", "is empty"),
        (Frame { depth: &depth[..], labels: &labels[..], height: 2, width: 0 }, "frame", "is empty"),
        (Frame { depth: &depth[..5], labels: &labels[..], height: 2, width: 3 }, "depth", "has 5 samples"),
        (Frame { depth: &depth[..], labels: &labels[..4], height: 2, width: 3 }, "labels", "has 4 labels"),
        (Frame { depth: &depth[..], labels: &labels[..], height: usize::MAX, width: 2 }, "frame", "more pixels"),
    ];
    for (fr, input, problem) in cases {
        for err in [
            extract_instances(&fr, &[0], &CAM, &PARAMS).unwrap_err(),
            occlusion_boundary(&fr, &[0], &PARAMS).unwrap_err(),
        ] {
            let (i, p) = input_error(err);
            assert_eq!(i, input);
            assert!(p.contains(problem), "{p}");
        }
    }
}

#[test]
fn bad_parameters_are_refused() {
    let (depth, labels) = (vec![800u16; 4], vec![1u8; 4]);
    let fr = Frame { depth: &depth, labels: &labels, height: 2, width: 2 };
    let nan = f64::NAN;
    let cams = [
        ("fx", Pinhole { fx: 0.0, ..CAM }),
        ("fx", Pinhole { fx: -1.0, ..CAM }),
        ("fy", Pinhole { fy: nan, ..CAM }),
        ("fy", Pinhole { fy: f64::INFINITY, ..CAM }),
        ("cx", Pinhole { cx: nan, ..CAM }),
        ("cy", Pinhole { cy: f64::NEG_INFINITY, ..CAM }),
    ];
    for (name, cam) in cams {
        match extract_instances(&fr, &[0], &cam, &PARAMS).unwrap_err() {
            KernelError::InvalidParameter { name: n, .. } => assert_eq!(n, name),
            other => panic!("{other:?}"),
        }
    }
    let params = [
        ("depth_unit", DepthParams { unit: 0.0, ..PARAMS }),
        ("depth_unit", DepthParams { unit: nan, ..PARAMS }),
        ("depth_min", DepthParams { min: -0.5, ..PARAMS }),
        ("depth_min", DepthParams { min: f64::INFINITY, ..PARAMS }),
        ("depth_max", DepthParams { max: 0.26, ..PARAMS }),
        ("depth_max", DepthParams { max: nan, ..PARAMS }),
        ("occlusion_margin", DepthParams { margin: -0.1, ..PARAMS }),
        ("occlusion_margin", DepthParams { margin: nan, ..PARAMS }),
    ];
    for (name, p) in params {
        for err in [extract_instances(&fr, &[0], &CAM, &p).unwrap_err(), occlusion_boundary(&fr, &[0], &p).unwrap_err()]
        {
            match err {
                KernelError::InvalidParameter { name: n, .. } => assert_eq!(n, name),
                other => panic!("{other:?}"),
            }
        }
    }
}

#[test]
fn instances_are_sorted_and_keep_row_major_order() {
    // 3x4: label 9 first in the image, then 2; 0 is background.
    let labels = [9u8, 9, 0, 2, 2, 9, 0, 2, 0, 0, 0, 9];
    let depth = [700u16, 0, 700, 700, 700, 700, 700, 700, 700, 700, 700, 3000];
    let fr = Frame { depth: &depth, labels: &labels, height: 3, width: 4 };
    let got = extract_instances(&fr, &[0], &CAM, &PARAMS).unwrap();
    let summary: Vec<_> = got.iter().map(|i| (i.id, i.n_pixels, i.pixels.clone())).collect();
    // 9 at pixel 1 has no depth, at pixel 11 one beyond the 2.5 m range: counted, not emitted.
    assert_eq!(summary, vec![(2, 3, vec![3, 4, 7]), (9, 4, vec![0, 5])]);
}

#[test]
fn colours_are_gathered_and_bad_indices_refused() {
    let rgb: Vec<u8> = (0..12).collect(); // 4 pixels
    let got = gather_colors(&rgb, &[3, 0]).unwrap();
    assert_eq!(got, vec![9.0 / 255.0, 10.0 / 255.0, 11.0 / 255.0, 0.0, 1.0 / 255.0, 2.0 / 255.0]);
    assert_eq!(gather_colors(&[0.5f32, 0.25, 1.0], &[0]).unwrap(), vec![0.5, 0.25, 1.0]);
    for bad in [4i64, -1, i64::MAX] {
        let (input, problem) = input_error(gather_colors(&rgb, &[0, bad]).unwrap_err());
        assert_eq!(input, "pixels");
        assert!(problem.contains("outside the 4-pixel colour image"), "{problem}");
    }
    let (input, problem) = input_error(gather_colors(&rgb[..11], &[0]).unwrap_err());
    assert_eq!(input, "color");
    assert!(problem.contains("not 3 channels per pixel"), "{problem}");
}
