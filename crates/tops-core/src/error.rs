//! The one error type of the core.  Every variant names the offending input and the fix;
//! the Python binding maps each variant onto a `thor.errors` class (all `ValueError`s).

/// Why a TOPS computation refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TopsError {
    /// The cloud has no points.
    #[error("{input} is empty: a TOPS descriptor needs at least one point")]
    EmptyCloud {
        /// Name of the input, e.g. `points` or `clouds[3]`.
        input: String,
    },

    /// A coordinate is NaN or infinite.
    #[error(
        "{input}[{row}, {col}] is {value}: coordinates must be finite; drop such rows first \
         (e.g. points[np.isfinite(points).all(axis=1)])"
    )]
    NonFinite {
        /// Name of the input.
        input: String,
        /// Row (point index) of the bad value.
        row: usize,
        /// Column (0 = x, 1 = y, 2 = z).
        col: usize,
        /// The bad value.
        value: f64,
    },

    /// A parameter is outside its valid range.
    #[error("{name} = {value}: {requirement}")]
    InvalidParameter {
        /// Parameter name as the user sees it (`sigma1`, `sigma2`, `alpha`).
        name: &'static str,
        /// The value given.
        value: f64,
        /// What a valid value looks like.
        requirement: &'static str,
    },

    /// The cloud is so large relative to the slice/strip thickness that the slice or
    /// strip indices do not fit (a cloud in millimetres passed as metres, say).
    #[error(
        "{input} spans {extent} units along {axis}, which is {cells} {what} of thickness \
         {thickness}; at most {limit} are supported -- is the cloud in the expected units \
         (metres x sigma_s)?"
    )]
    ExtentTooLarge {
        /// Name of the input.
        input: String,
        /// `x` or `z` (after the alpha rotation).
        axis: &'static str,
        /// Extent along that axis.
        extent: f64,
        /// Number of strips/slices that extent needs.
        cells: f64,
        /// `strips` or `slices`.
        what: &'static str,
        /// The thickness used (sigma2 or sigma1).
        thickness: f64,
        /// The supported maximum.
        limit: u64,
    },

    /// A vertex/edge filtration that is not a filtration.
    #[error("filtration {what}")]
    InvalidFiltration {
        /// What is wrong, naming the vertex or edge index.
        what: String,
    },
}

/// Result alias of the core.
pub type Result<T> = std::result::Result<T, TopsError>;
