//! Criterion benchmarks: `frame::extract_instances` on 320x240, 640x480 and 1280x720
//! frames with six objects in front of a wall (the layout of `benches/bench_frames.py`),
//! and `frame::occlusion_boundary` at 1280x720.  Run from the repo root:
//! `cargo bench -p thor-kernels --bench frame`.
//!
//! Measured on the shared 2-core machine (load average ~2): extract_instances 55 us,
//! 172 us and 1.09 ms; occlusion_boundary 256 us.  The 1280x720 case is slower per pixel
//! than the others because its per-instance point arrays (up to ~0.5 MB) are above glibc's
//! default mmap threshold (128 KiB): freeing them each iteration returns the pages, so
//! every iteration pays the page faults again (perf: ~30 % of the time).  In a Python loop
//! over real frames perf puts page faults below 1 %.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use thor_kernels::frame::{extract_instances, occlusion_boundary, DepthParams, Frame, Pinhole};

/// A millimetre depth image and a uint8 label map: a wall (label 0) at 1.2 m and six
/// elliptical objects (labels 1..6) at 0.6-0.9 m, overlapping in pairs so that some occlude
/// others, each 0.5-2.5 % of the image (4k-21k pixels at 1280x720), with 2 % of the
/// pixels invalid (raw 0) as a real sensor's holes.
fn scene(width: usize, height: usize) -> (Vec<u16>, Vec<u8>) {
    let (wf, hf) = (width as f64, height as f64);
    // (centre x, centre y, semi-axis x, semi-axis y) as fractions of the image, depth mm.
    let objects = [
        (0.30, 0.35, 0.060, 0.090, 650.0),
        (0.38, 0.42, 0.050, 0.070, 700.0),
        (0.55, 0.40, 0.045, 0.080, 750.0),
        (0.70, 0.60, 0.040, 0.045, 800.0),
        (0.62, 0.68, 0.090, 0.080, 850.0),
        (0.45, 0.72, 0.035, 0.060, 900.0),
    ];
    let mut depth = vec![1200u16; width * height];
    let mut labels = vec![0u8; width * height];
    let mut s: u64 = 0x9e37_79b9_7f4a_7c15;
    for r in 0..height {
        for c in 0..width {
            let (x, y) = (c as f64 / wf, r as f64 / hf);
            let idx = r * width + c;
            let mut best = (1200.0, 0u8);
            for (k, &(ox, oy, ax, ay, z)) in objects.iter().enumerate() {
                let q = ((x - ox) / ax).powi(2) + ((y - oy) / ay).powi(2);
                let zk = z + 60.0 * q; // rounded towards the camera in the middle
                if q <= 1.0 && zk < best.0 {
                    best = (zk, k as u8 + 1);
                }
            }
            depth[idx] = best.0.round() as u16;
            labels[idx] = best.1;
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            if (s >> 33).is_multiple_of(50) {
                depth[idx] = 0;
            }
        }
    }
    (depth, labels)
}

fn camera(width: usize, height: usize) -> Pinhole {
    let f = 920.0 * width as f64 / 1280.0;
    Pinhole { fx: f, fy: f, cx: (width as f64 - 1.0) / 2.0, cy: (height as f64 - 1.0) / 2.0 }
}

const PARAMS: DepthParams = DepthParams { unit: 0.001, min: 0.26, max: 2.5, margin: 0.0 };

fn bench_extract(c: &mut Criterion) {
    let mut g = c.benchmark_group("extract_instances");
    for (w, h) in [(320usize, 240usize), (640, 480), (1280, 720)] {
        let (depth, labels) = scene(w, h);
        let frame = Frame { depth: &depth, labels: &labels, height: h, width: w };
        let cam = camera(w, h);
        g.throughput(Throughput::Elements((w * h) as u64));
        g.bench_with_input(BenchmarkId::from_parameter(format!("{w}x{h}")), &frame, |b, fr| {
            b.iter(|| extract_instances(black_box(fr), &[0u8], &cam, &PARAMS).unwrap())
        });
    }
    g.finish();

    let (w, h) = (1280usize, 720usize);
    let (depth, labels) = scene(w, h);
    let frame = Frame { depth: &depth, labels: &labels, height: h, width: w };
    let mut g = c.benchmark_group("occlusion_boundary");
    g.throughput(Throughput::Elements((w * h) as u64));
    g.bench_function("1280x720", |b| b.iter(|| occlusion_boundary(black_box(&frame), &[0u8], &PARAMS).unwrap()));
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_extract
}
criterion_main!(benches);
