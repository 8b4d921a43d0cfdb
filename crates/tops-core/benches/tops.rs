//! Criterion benchmarks: TOPS diagrams per cloud for 1k, 5k and 50k points, closed form
//! and union-find, and the parallel batch.  Run from the repo root: `cargo bench`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use tops_core::{diagrams_batch, diagrams_with, Method, TopsParams};

/// A can-like partial view (scaled units: a 7 cm x 10 cm can times sigma_s = 2.5): points
/// on the half of a cylinder's side that faces a camera, plus its top disc.
fn can_view(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let (r, h) = (0.0875, 0.25);
    (0..n)
        .map(|k| {
            if k % 5 == 0 {
                let (a, rr) = (next() * std::f64::consts::TAU, r * next().sqrt());
                [rr * a.cos(), rr * a.sin(), h]
            } else {
                let a = next() * std::f64::consts::PI;
                [r * a.cos(), r * a.sin(), next() * h]
            }
        })
        .collect()
}

fn bench_diagrams(c: &mut Criterion) {
    let params = TopsParams::default();
    let mut g = c.benchmark_group("diagrams");
    for n in [1_000usize, 5_000, 50_000] {
        let cloud = can_view(n, n as u64);
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("closed_form", n), &cloud, |b, cl| {
            b.iter(|| diagrams_with(black_box(cl), &params, Method::ClosedForm, "points").unwrap())
        });
        g.bench_with_input(BenchmarkId::new("union_find", n), &cloud, |b, cl| {
            b.iter(|| diagrams_with(black_box(cl), &params, Method::UnionFind, "points").unwrap())
        });
    }
    g.finish();

    let clouds: Vec<Vec<[f64; 3]>> = (0..64).map(|k| can_view(5_000, 1000 + k)).collect();
    let views: Vec<&[[f64; 3]]> = clouds.iter().map(Vec::as_slice).collect();
    let mut g = c.benchmark_group("batch");
    g.throughput(Throughput::Elements(views.len() as u64));
    g.bench_function("closed_form_64x5k", |b| {
        b.iter(|| diagrams_batch(black_box(&views), &params, Method::ClosedForm))
    });
    g.finish();
}

criterion_group!(benches, bench_diagrams);
criterion_main!(benches);
