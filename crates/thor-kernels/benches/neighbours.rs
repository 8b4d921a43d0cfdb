//! Criterion bench of the neighbourhood and voxel kernels on a box surface sampled at
//! 3 mm (1k, 5k, 50k points), radius 1.5 cm: the clouds radius outlier removal sees.
//! Throughput is points per second; the growth exponent is the slope of log time
//! against log points between sizes.
//!
//! Measured (shared 2-core machine at load ~4, so absolute figures are pessimistic):
//!
//! | kernel                   | 1,014 pts | 5,046 pts | 49,686 pts | exponent |
//! |--------------------------|-----------|-----------|------------|----------|
//! | radius_counts            | 0.21 ms   | 1.23 ms   | 10.95 ms   | 1.01     |
//! | radius_graph (+ moments) | 0.89 ms   | 4.24 ms   | 42.1 ms    | 0.99     |
//! | csr_sums, 14 columns     | 0.17 ms   | 0.80 ms   | 10.5 ms    | 1.05     |
//! | nearest_within (5 %)     | 0.09 ms   | 0.56 ms   | 4.29 ms    | 0.99     |
//! | voxel_downsample (3x)    | 0.08 ms   | 0.50 ms   | 3.95 ms    | 0.99     |

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use thor_kernels::{csr_sums, nearest_within, radius_counts, radius_graph, voxel_downsample};

const SPACING: f64 = 0.003;
const RADIUS: f64 = 0.015;

/// A closed box surface of about `n` points on a 3 mm lattice (each face a grid), with
/// a deterministic sub-millimetre jitter so no two distances tie.
fn box_surface(n: usize) -> Vec<[f64; 3]> {
    // 6 faces of k x k points: k = sqrt(n / 6).
    let k = ((n as f64 / 6.0).sqrt().round() as usize).max(2);
    let side = k as f64 * SPACING;
    let mut out = Vec::with_capacity(6 * k * k);
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut jitter = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.2 * SPACING
    };
    for axis in 0..3 {
        for level in [0.0, side] {
            for u in 0..k {
                for v in 0..k {
                    let mut p = [0.0; 3];
                    p[axis] = level + jitter();
                    p[(axis + 1) % 3] = u as f64 * SPACING + jitter();
                    p[(axis + 2) % 3] = v as f64 * SPACING + jitter();
                    out.push(p);
                }
            }
        }
    }
    out
}

fn bench(c: &mut Criterion) {
    for n in [1_000usize, 5_000, 50_000] {
        let pts = box_surface(n);
        let mut g = c.benchmark_group(format!("{}_points", pts.len()));
        g.throughput(Throughput::Elements(pts.len() as u64));
        g.bench_function(BenchmarkId::new("radius_counts", pts.len()), |b| {
            b.iter(|| radius_counts("points", black_box(&pts), RADIUS).unwrap())
        });
        g.bench_function(BenchmarkId::new("radius_graph", pts.len()), |b| {
            b.iter(|| radius_graph("points", black_box(&pts), RADIUS).unwrap())
        });
        let graph = radius_graph("points", &pts, RADIUS).unwrap();
        let weights: Vec<f64> = (0..pts.len() * 14).map(|v| (v as f64).sin()).collect();
        g.bench_function(BenchmarkId::new("csr_sums_14", pts.len()), |b| {
            b.iter(|| csr_sums(&graph.offsets, &graph.indices, black_box(&weights), 14).unwrap())
        });
        let queries: Vec<[f64; 3]> = pts.iter().step_by(20).map(|p| [p[0] + 0.001, p[1], p[2]]).collect();
        g.bench_function(BenchmarkId::new("nearest_within", pts.len()), |b| {
            b.iter(|| nearest_within("targets", black_box(&pts), "queries", &queries, RADIUS).unwrap())
        });
        // The voxel grid sees the raw cloud: about 3 raw points per 3 mm voxel.
        let raw: Vec<[f64; 3]> =
            pts.iter().flat_map(|p| [*p, [p[0] + 0.0007, p[1], p[2]], [p[0], p[1] + 0.0007, p[2]]]).collect();
        g.bench_function(BenchmarkId::new("voxel_downsample_3x", pts.len()), |b| {
            b.iter(|| voxel_downsample("points", black_box(&raw), SPACING, None, None).unwrap())
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
