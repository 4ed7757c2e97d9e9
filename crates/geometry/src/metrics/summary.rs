//! Mean, median and threshold accuracies of a list of errors.

use serde::{Deserialize, Serialize};

use super::pose::PoseError;
use crate::GeometryError;

/// Rotation accuracy thresholds of the protocol, in degrees.
pub const ROTATION_THRESHOLDS_DEG: [f64; 3] = [5.0, 10.0, 45.0];

/// Translation accuracy thresholds of the protocol, in centimetres.
pub const TRANSLATION_THRESHOLDS_CM: [f64; 3] = [5.0, 10.0, 25.0];

/// The share of errors at or below one threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Accuracy {
    /// The threshold, in the errors' unit.
    pub threshold: f64,
    /// Percentage (0 to 100) of the errors `<= threshold`.
    pub percent: f64,
}

/// Summary statistics of a list of errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    /// How many errors the mean and median are taken over.
    pub count: usize,
    /// The arithmetic mean.
    pub mean: f64,
    /// The median (the mean of the two middle values for an even count).
    pub median: f64,
    /// Accuracy at each threshold, in the order given.
    pub accuracy: Vec<Accuracy>,
}

/// Rotation and translation summaries of a set of pose estimates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseSummary {
    /// Rotation errors in degrees, accuracies at [`ROTATION_THRESHOLDS_DEG`].
    pub rotation_deg: ErrorSummary,
    /// Translation errors in centimetres, accuracies at [`TRANSLATION_THRESHOLDS_CM`].
    pub translation_cm: ErrorSummary,
}

/// Mean, median and the percentage of errors `<=` each threshold.
///
/// Rejects an empty list and non-finite errors or thresholds.
///
/// ```
/// # use anchorreg_geometry::metrics::summarize;
/// let s = summarize(&[1.0, 3.0, 8.0, 20.0], &[5.0, 10.0]).unwrap();
/// approx::assert_relative_eq!(s.mean, 8.0);
/// approx::assert_relative_eq!(s.median, 5.5);
/// approx::assert_relative_eq!(s.accuracy[0].percent, 50.0);
/// approx::assert_relative_eq!(s.accuracy[1].percent, 75.0);
/// ```
pub fn summarize(errors: &[f64], thresholds: &[f64]) -> Result<ErrorSummary, GeometryError> {
    summarize_with_failures(errors, 0, thresholds)
}

/// As [`summarize`], with `failures` further cases that have no finite error: they count
/// against every accuracy but not in the mean and median.
pub(crate) fn summarize_with_failures(
    errors: &[f64],
    failures: usize,
    thresholds: &[f64],
) -> Result<ErrorSummary, GeometryError> {
    if errors.is_empty() {
        return Err(GeometryError::EmptyInput { what: "error list" });
    }
    if let Some(index) = errors.iter().position(|e| !e.is_finite()) {
        return Err(GeometryError::NonFiniteAt {
            what: "error list",
            index,
        });
    }
    if let Some(index) = thresholds.iter().position(|e| !e.is_finite()) {
        return Err(GeometryError::NonFiniteAt {
            what: "accuracy thresholds",
            index,
        });
    }
    let mut sorted = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let mean = sorted.iter().sum::<f64>() / n as f64;
    let median = median_of_sorted(&sorted);
    let total = (n + failures) as f64;
    let accuracy = thresholds
        .iter()
        .map(|&threshold| {
            // Number of sorted errors <= threshold.
            let within = sorted.partition_point(|&e| e <= threshold);
            Accuracy {
                threshold,
                percent: 100.0 * within as f64 / total,
            }
        })
        .collect();
    Ok(ErrorSummary {
        count: n,
        mean,
        median,
        accuracy,
    })
}

/// The median of `values` (the mean of the two middle values for an even count), NaN for
/// an empty list; NaN entries sort last ([`f64::total_cmp`]).
///
/// ```
/// # use anchorreg_geometry::metrics::median;
/// approx::assert_relative_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
/// approx::assert_relative_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
/// assert!(median(&[]).is_nan());
/// ```
pub fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    median_of_sorted(&sorted)
}

/// The median of an ascending list, NaN when empty.
fn median_of_sorted(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
}

/// Summaries of rotation (5/10/45 degrees) and translation (5/10/25 cm) errors.
pub fn summarize_pose_errors(errors: &[PoseError]) -> Result<PoseSummary, GeometryError> {
    let rot: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
    let trans: Vec<f64> = errors.iter().map(|e| e.translation_cm).collect();
    Ok(PoseSummary {
        rotation_deg: summarize(&rot, &ROTATION_THRESHOLDS_DEG)?,
        translation_cm: summarize(&trans, &TRANSLATION_THRESHOLDS_CM)?,
    })
}
