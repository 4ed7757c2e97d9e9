//! Robust losses on the squared pixel residual `s = |r|^2`, for IRLS.

/// A robust loss `rho(s)` of the squared residual `s = |r|^2` (px^2). IRLS weighs each
/// residual by `rho'(s)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobustLoss {
    /// `rho(s) = s`: plain least squares.
    Squared,
    /// `rho(s) = s` for `|r| <= delta`, `2 delta |r| - delta^2` beyond (px).
    Huber {
        /// The residual norm (px) where the loss turns linear.
        delta: f64,
    },
    /// `rho(s) = c^2 ln(1 + s / c^2)` (px).
    Cauchy {
        /// The scale `c` (px).
        scale: f64,
    },
}

impl RobustLoss {
    /// `rho(s)`.
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            RobustLoss::Squared => s,
            RobustLoss::Huber { delta } => {
                if s <= delta * delta {
                    s
                } else {
                    2.0 * delta * s.sqrt() - delta * delta
                }
            }
            RobustLoss::Cauchy { scale } => {
                let c2 = scale * scale;
                c2 * (s / c2).ln_1p()
            }
        }
    }

    /// The IRLS weight `rho'(s)`, in `(0, 1]`.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            RobustLoss::Squared => 1.0,
            RobustLoss::Huber { delta } => {
                if s <= delta * delta {
                    1.0
                } else {
                    delta / s.sqrt()
                }
            }
            RobustLoss::Cauchy { scale } => 1.0 / (1.0 + s / (scale * scale)),
        }
    }

    /// Whether the parameters are finite and positive.
    pub(crate) fn is_valid(&self) -> bool {
        match *self {
            RobustLoss::Squared => true,
            RobustLoss::Huber { delta: p } | RobustLoss::Cauchy { scale: p } => {
                p.is_finite() && p > 0.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numdiff::gradient;
    use approx::assert_relative_eq;

    #[test]
    fn weights_are_the_derivatives_of_rho() {
        for loss in [
            RobustLoss::Squared,
            RobustLoss::Huber { delta: 2.0 },
            RobustLoss::Cauchy { scale: 3.0 },
        ] {
            for s in [0.01, 1.0, 3.9, 4.1, 25.0, 400.0] {
                let fd = gradient(|x| loss.rho(x[0]), &[s], 1e-6)[0];
                assert_relative_eq!(loss.weight(s), fd, epsilon = 1e-7);
            }
        }
    }
}
