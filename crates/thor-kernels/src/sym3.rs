//! Closed-form eigen-analysis of symmetric 3 x 3 matrices (Smith 1961, trigonometric):
//! the eigenvalues ascending and a unit eigenvector of the smallest.  The same formulas,
//! in the same order, as the NumPy `sym3_eigenvalues` / `sym3_smallest_eigenvector` of
//! `thor._neighbourhood` (they differ only by the last bits of `acos` / `cos`).

use crate::error::{KernelError, Result};

/// Per matrix, the eigenvalues ascending and the unit eigenvector of the smallest.
pub type Eigen = (Vec<[f64; 3]>, Vec<[f64; 3]>);

/// Eigenvalues (ascending) and unit eigenvectors of the smallest eigenvalue of symmetric
/// matrices given as entries xx, xy, xz, yy, yz, zz.  An undefined direction (the three
/// rows of `A - lambda_min I` pairwise parallel or zero) gives a NaN vector.
pub fn sym3_eigen(input: &str, cov6: &[[f64; 6]]) -> Result<Eigen> {
    if let Some((i, m)) = cov6.iter().enumerate().find(|(_, m)| !m.iter().all(|v| v.is_finite())) {
        return Err(KernelError::InvalidInput {
            input: input.to_string(),
            problem: format!("matrix {i} is {m:?}: entries must be finite; drop the rows of invalid neighbourhoods"),
        });
    }
    let mut values = Vec::with_capacity(cov6.len());
    let mut vectors = Vec::with_capacity(cov6.len());
    for m in cov6 {
        let lam = eigenvalues(m);
        values.push(lam);
        vectors.push(smallest_vector(m, lam[0]));
    }
    Ok((values, vectors))
}

fn eigenvalues(m: &[f64; 6]) -> [f64; 3] {
    // Scale to a unit largest entry so squares and cubes neither underflow nor overflow.
    let largest = m.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    let scale = if largest > 0.0 { largest } else { 1.0 };
    let [a00, a01, a02, a11, a12, a22] = m.map(|v| v / scale);
    let q = (a00 + a11 + a22) / 3.0;
    let (b00, b11, b22) = (a00 - q, a11 - q, a22 - q);
    let off = a01 * a01 + a02 * a02 + a12 * a12;
    let p = ((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0).sqrt();
    let safe = if p > 0.0 { p } else { 1.0 };
    // det(B) / 2 with B = (A - q I) / p.
    let det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02);
    let r = (det / (2.0 * (safe * safe * safe))).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let hi = q + 2.0 * p * phi.cos();
    let lo = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    let mid = 3.0 * q - hi - lo;
    let mut out = [lo * scale, mid * scale, hi * scale];
    // Rounding can swap nearly equal values; sorting three keeps the contract.
    out.sort_by(f64::total_cmp);
    out
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn smallest_vector(m: &[f64; 6], lam: f64) -> [f64; 3] {
    // The direction does not depend on the matrix's scale: scaling to a unit largest entry
    // keeps the cross products' squares clear of underflow for tiny matrices (1e-60).
    let largest = m.iter().fold(lam.abs(), |acc, v| acc.max(v.abs()));
    let s = if largest > 0.0 && largest.is_finite() { largest } else { 1.0 };
    let [a00, a01, a02, a11, a12, a22] = m.map(|v| v / s);
    let lam = lam / s;
    let r0 = [a00 - lam, a01, a02];
    let r1 = [a01, a11 - lam, a12];
    let r2 = [a02, a12, a22 - lam];
    // The largest of the three cross products (the first on ties).
    let mut best = [f64::NAN; 3];
    let mut best_n2 = f64::NEG_INFINITY;
    for c in [cross(r0, r1), cross(r0, r2), cross(r1, r2)] {
        let n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
        if n2 > best_n2 {
            best = c;
            best_n2 = n2;
        }
    }
    let norm = best_n2.sqrt();
    if norm > 0.0 {
        best.map(|v| v / norm)
    } else {
        [f64::NAN; 3]
    }
}
