//! Many independent Sinkhorn problems at once, forward and backward: the all-pairs matching
//! of a clip.

use rayon::prelude::*;

use super::scalar::SinkhornScalar;
use super::{
    BackwardOptions, PlanGradient, SinkhornGradient, SinkhornOptions, SinkhornOutput,
    SinkhornProblem, sinkhorn, sinkhorn_backward,
};
use crate::error::MatchingError;

/// Runs the fast path ([`sinkhorn`]) on every problem in parallel, one result per problem
/// in input order. Problems may differ in shape; one bad problem fails only its own slot.
///
/// ```
/// use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn_batch};
/// let a = [1.0, 0.0, 0.0, 1.0];
/// let b = [0.5, 2.0, -1.0];
/// let problems = [SinkhornProblem::new(&a, 2, 2, 0.0), SinkhornProblem::new(&b, 1, 3, 0.0)];
/// let results = sinkhorn_batch(&problems, &SinkhornOptions::default());
/// assert_eq!(results.len(), 2);
/// assert_eq!(results[1].as_ref().unwrap().plan.len(), 2 * 4);
/// ```
pub fn sinkhorn_batch<T: SinkhornScalar>(
    problems: &[SinkhornProblem<'_, T>],
    options: &SinkhornOptions,
) -> Vec<Result<SinkhornOutput<T>, MatchingError>> {
    problems.par_iter().map(|p| sinkhorn(p, options)).collect()
}

/// Runs [`sinkhorn_backward`] on every `(forward, gradient)` pair in parallel, one result
/// per pair in input order.
///
/// ```
/// use anchorreg_matching::sinkhorn::{
///     BackwardOptions, PlanGradient, SinkhornOptions, SinkhornProblem, sinkhorn_backward_batch,
///     sinkhorn_batch,
/// };
/// let a = [1.0, 0.0, 0.0, 1.0];
/// let fwd = sinkhorn_batch(&[SinkhornProblem::new(&a, 2, 2, 0.0)], &SinkhornOptions::default());
/// let fwd = fwd[0].as_ref().unwrap();
/// let w = vec![1.0; 4];
/// let grads = sinkhorn_backward_batch(&[(fwd, PlanGradient::Inner(&w))], &BackwardOptions::default());
/// assert_eq!(grads[0].as_ref().unwrap().scores.len(), 4);
/// ```
pub fn sinkhorn_backward_batch<T: SinkhornScalar>(
    pairs: &[(&SinkhornOutput<T>, PlanGradient<'_, T>)],
    options: &BackwardOptions,
) -> Vec<Result<SinkhornGradient<T>, MatchingError>> {
    pairs
        .par_iter()
        .map(|(fwd, grad)| sinkhorn_backward(fwd, *grad, options))
        .collect()
}
