//! Central finite differences and example sets for checking analytic derivatives
//! (in the style of sophus-rs): every Jacobian and vector-Jacobian product of the crate is
//! tested against [`gradient`] or [`jacobian`] over [`example_rotation_vectors`] and
//! [`example_twists`], which include near-identity and near-`pi` rotations.

use nalgebra::{DMatrix, DVector, Vector3};

use crate::se3::Twist;

/// The central-difference gradient of `f` at `x` with step `h`:
/// `g_k = (f(x + h e_k) - f(x - h e_k)) / (2 h)`.
pub fn gradient<F: FnMut(&[f64]) -> f64>(mut f: F, x: &[f64], h: f64) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|k| {
            xp[k] = x[k] + h;
            let fp = f(&xp);
            xp[k] = x[k] - h;
            let fm = f(&xp);
            xp[k] = x[k];
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

/// The central-difference Jacobian (rows: outputs, columns: inputs) of `f` at `x`.
pub fn jacobian<F: FnMut(&[f64]) -> Vec<f64>>(mut f: F, x: &[f64], h: f64) -> DMatrix<f64> {
    let mut xp = x.to_vec();
    let mut cols = Vec::with_capacity(x.len());
    for k in 0..x.len() {
        xp[k] = x[k] + h;
        let fp = DVector::from_vec(f(&xp));
        xp[k] = x[k] - h;
        let fm = DVector::from_vec(f(&xp));
        xp[k] = x[k];
        cols.push((fp - fm) / (2.0 * h));
    }
    DMatrix::from_columns(&cols)
}

/// Rotation vectors covering the identity, tiny angles on both sides of the Taylor switch,
/// generic angles, and angles just below `pi` (where `Log` changes branch).
pub fn example_rotation_vectors() -> Vec<Vector3<f64>> {
    let pi = std::f64::consts::PI;
    let axes = [
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(1.0, -2.0, 0.5).normalize(),
        Vector3::new(-0.3, 0.4, 0.866).normalize(),
    ];
    let angles = [
        0.0,
        1e-7,
        1e-3,
        0.0999,
        0.1001,
        0.7,
        2.0,
        2.9,
        pi - 1e-2,
        pi - 1e-4,
    ];
    let mut out = Vec::new();
    for (i, theta) in angles.iter().enumerate() {
        out.push(*theta * axes[i % axes.len()]);
    }
    out
}

/// Twists `[v; omega]` pairing [`example_rotation_vectors`] with zero, small and large
/// translations.
pub fn example_twists() -> Vec<Twist> {
    let vs = [
        Vector3::zeros(),
        Vector3::new(1e-4, -2e-4, 3e-4),
        Vector3::new(0.5, -1.0, 2.0),
        Vector3::new(-3.0, 0.2, 0.1),
    ];
    example_rotation_vectors()
        .iter()
        .enumerate()
        .map(|(i, w)| crate::se3::twist(&vs[i % vs.len()], w))
        .collect()
}
