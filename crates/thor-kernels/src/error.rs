//! The one error type of the kernels.  Every variant names the offending input and the
//! fix; the Python binding maps each onto a `thor.errors` class (all `ValueError`s).

/// Why a kernel refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KernelError {
    /// An input array is malformed (wrong length, non-finite value, too many points).
    #[error("{input}: {problem}")]
    InvalidInput {
        /// Name of the input, e.g. `points`.
        input: String,
        /// What is wrong and how to fix it.
        problem: String,
    },
    /// The input is well-formed but has no extent the kernel needs (e.g. collinear points
    /// for a rectangle).
    #[error("{input}: {problem}")]
    Degenerate {
        /// Name of the input.
        input: String,
        /// What is missing and how to fix it.
        problem: String,
    },
    /// A parameter is out of range.
    #[error("{name} = {value}: {problem}")]
    InvalidParameter {
        /// Parameter name, e.g. `radius`.
        name: &'static str,
        /// The value given, formatted.
        value: String,
        /// The valid range.
        problem: String,
    },
}

/// Result type of the kernels.
pub type Result<T> = std::result::Result<T, KernelError>;
