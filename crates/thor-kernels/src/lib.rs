//! # thor-kernels
//!
//! Compiled kernels for the hot numeric primitives of thor's recognition pipeline that
//! are not the TOPS descriptor (that is `tops-core`).  The pipeline itself stays in
//! Python; each kernel here replaces one NumPy/SciPy step and is property-tested against
//! it.  No Python here: the `thor-py` crate is the binding.

mod error;
pub mod frame;
pub mod rect;

pub use error::{KernelError, Result};
