//! The error type of the geometry crate.

/// Everything that can go wrong in the geometry crate, with the offending value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A value that must be finite was NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which input held the value.
        what: &'static str,
    },
    /// A matrix that must be a rotation is not orthonormal with determinant +1.
    #[error(
        "not a rotation matrix (orthogonality error {orthogonality_error:.3e}, det {determinant:.6})"
    )]
    NotARotation {
        /// `|R^T R - I|_F`.
        orthogonality_error: f64,
        /// `det(R)`.
        determinant: f64,
    },
    /// Camera intrinsics that cannot describe a pinhole camera.
    #[error("invalid intrinsics: {reason}")]
    InvalidIntrinsics {
        /// What is wrong with them.
        reason: String,
    },
    /// A weight that must be non-negative is negative.
    #[error("negative weight {value} in {what} at index {index}")]
    NegativeWeight {
        /// Which weight list.
        what: &'static str,
        /// The position of the weight.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// All weights are zero, so no weighted estimate exists.
    #[error("all weights in {what} are zero")]
    ZeroTotalWeight {
        /// Which weight list.
        what: &'static str,
    },
    /// Fewer elements than an estimate needs.
    #[error("{what} has {found} usable elements, at least {needed} are needed")]
    TooFewPoints {
        /// Which input.
        what: &'static str,
        /// How many usable elements it has.
        found: usize,
        /// How many are needed.
        needed: usize,
    },
    /// A point set whose weighted spread is (nearly) collinear or coincident, so a rotation
    /// is not determined; carries the singular values of the offending 3x3 matrix.
    #[error("degenerate {what}: singular values {singular_values:?}")]
    DegeneratePoints {
        /// Which matrix (e.g. the centred weighted covariance of the source points).
        what: &'static str,
        /// Its singular values, largest first.
        singular_values: [f64; 3],
    },
    /// A point that must lie in front of a camera does not.
    #[error("{what} {index} is not in front of the camera (depth {depth})")]
    BehindCamera {
        /// Which input.
        what: &'static str,
        /// The point's position in the input.
        index: usize,
        /// Its depth along the optical axis.
        depth: f64,
    },
    /// An anchor observed in too few frames for the requested refinement.
    #[error("anchor {anchor} has {found} observations, at least {needed} are needed")]
    TooFewObservations {
        /// The anchor's index.
        anchor: usize,
        /// Its number of valid observations.
        found: usize,
        /// How many are needed.
        needed: usize,
    },
    /// A line of a TUM trajectory file that cannot be read.
    #[error("trajectory line {line}: {reason}")]
    TrajectoryParse {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// An input that must hold at least one element was empty.
    #[error("empty input: {what}")]
    EmptyInput {
        /// Which input was empty.
        what: &'static str,
    },
    /// Two inputs that must have the same length do not.
    #[error("length mismatch: {what} has {found} elements, expected {expected}")]
    LengthMismatch {
        /// Which input has the wrong length.
        what: &'static str,
        /// The length it must have.
        expected: usize,
        /// The length it has.
        found: usize,
    },
    /// A non-finite value at a known position of an input list.
    #[error("non-finite value in {what} at index {index}")]
    NonFiniteAt {
        /// Which input held the value.
        what: &'static str,
        /// The position of the offending element.
        index: usize,
    },
    /// A scalar argument outside its valid range.
    #[error("invalid {what} = {value}: {reason}")]
    InvalidValue {
        /// Which argument.
        what: &'static str,
        /// Its value.
        value: f64,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// An edge of a view graph that names a view outside `0..n_views` or joins a view to itself.
    #[error("edge {edge} ({i}, {j}) is invalid for {n_views} views")]
    InvalidEdge {
        /// The edge's position in the edge list.
        edge: usize,
        /// Its first view.
        i: usize,
        /// Its second view.
        j: usize,
        /// The number of views.
        n_views: usize,
    },
    /// Two edges of a view graph join the same pair of views (in either direction).
    #[error("edges {first} and {second} both join views {i} and {j}")]
    DuplicateEdge {
        /// The position of the first edge.
        first: usize,
        /// The position of the repeated edge.
        second: usize,
        /// One view of the pair.
        i: usize,
        /// The other view of the pair.
        j: usize,
    },
    /// Views that no chain of positive-confidence edges joins to view 0.
    #[error("view graph is disconnected: views {isolated:?} are not connected to view 0")]
    DisconnectedViews {
        /// The views outside view 0's connected component.
        isolated: Vec<usize>,
    },
    /// A dense matrix decomposition did not converge.
    #[error("{what} did not converge")]
    DecompositionFailed {
        /// Which decomposition.
        what: &'static str,
    },
    /// A synchronization row block that is zero or non-finite, so its projection onto
    /// SO(3) has no vector-Jacobian product.
    #[error("projection of view {view}'s block onto SO(3) is degenerate (sigma_1 {gap:.3e})")]
    DegenerateProjection {
        /// The view whose block is degenerate.
        view: usize,
        /// The block's largest singular value.
        gap: f64,
    },
}
