//! # thor-kernels
//!
//! Compiled kernels for the hot numeric primitives of thor's recognition pipeline that
//! are not the TOPS descriptor (that is `tops-core`).  The pipeline itself stays in
//! Python; each kernel here replaces one NumPy/SciPy step and is property-tested against
//! it.  No Python here: the `thor-py` crate is the binding.
//!
//! - [`radius_counts`], [`nearest_within`], [`radius_graph`], [`csr_sums`]: fixed-radius
//!   neighbourhoods on a uniform grid (radius outlier removal, normals, curvature).
//! - [`sym3_eigen`]: closed-form eigenvalues and normals of the neighbourhood covariances.
//! - [`voxel_downsample`]: Open3D's voxel grid, bit-identical to the NumPy version.
//! - [`frame`]: a depth frame and its instance labels -> per-instance camera-frame points
//!   with occlusion-boundary flags, in one pass.
//! - [`rect`]: the exact minimum-area rectangle of 2-D points (view normalization).

mod error;
pub mod frame;
mod grid;
mod neighbours;
pub mod rect;
mod sym3;
mod voxel;

pub use error::{KernelError, Result};
pub use grid::MAX_CELLS_PER_AXIS;
pub use neighbours::{
    csr_sums, nearest_within, radius_counts, radius_graph, radius_moments, radius_sums, RadiusGraph, RadiusMoments,
};
pub use sym3::{sym3_eigen, Eigen};
pub use voxel::{voxel_downsample, Voxels};
