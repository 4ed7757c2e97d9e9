//! The learned scalars of the method, stored as named 0-dimensional variables of the network's
//! `VarStore` so that they train with the rest and travel in every checkpoint:
//!
//! | variable | meaning |
//! |---|---|
//! | `scalars.coarse_dustbin` | Sinkhorn dustbin score of the anchor (coarse) matching |
//! | `scalars.fine_dustbin` | Sinkhorn dustbin score of the pixel-level matching |
//! | `scalars.log_sigma_spatial` | `log sigma_rs` of the spatial-coherence cost (metres) |
//! | `scalars.log_temperature` | `log tau`; descriptor dot products are divided by `tau` |
//! | `scalars.log_sigma_d` | `log sigma_d` of the distance embedding, only when learned |
//!
//! Positive quantities are stored as logarithms so that gradient steps keep them positive.

use tch::nn;
use tch::{Kind, Tensor};

use crate::config::{AttentionConfig, ScalarsConfig};

/// The learned scalars; every accessor returns a differentiable 0-dimensional tensor.
#[derive(Debug)]
pub struct LearnedScalars {
    coarse_dustbin: Tensor,
    fine_dustbin: Tensor,
    log_sigma_spatial: Tensor,
    log_temperature: Tensor,
    log_sigma_d: Option<Tensor>,
    fixed_sigma_d: Tensor,
}

/// The current values of the learned scalars as plain numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalarValues {
    /// Coarse Sinkhorn dustbin score.
    pub coarse_dustbin: f64,
    /// Fine Sinkhorn dustbin score.
    pub fine_dustbin: f64,
    /// `sigma_rs` of the spatial-coherence cost.
    pub sigma_spatial: f64,
    /// Softmax temperature.
    pub temperature: f64,
    /// `sigma_d` of the distance embedding (learned or fixed).
    pub sigma_d: f64,
}

/// Creates the scalars on `p` with the configured initial values (`sigma_d` is a variable
/// only when `attention.learn_sigma_d`).
pub fn learned_scalars(
    p: &nn::Path,
    config: &ScalarsConfig,
    attention: &AttentionConfig,
) -> LearnedScalars {
    let scalar = |name: &str, value: f64| p.var(name, &[], nn::Init::Const(value));
    LearnedScalars {
        coarse_dustbin: scalar("coarse_dustbin", config.coarse_dustbin),
        fine_dustbin: scalar("fine_dustbin", config.fine_dustbin),
        log_sigma_spatial: scalar("log_sigma_spatial", config.sigma_spatial.ln()),
        log_temperature: scalar("log_temperature", config.temperature.ln()),
        log_sigma_d: attention
            .learn_sigma_d
            .then(|| scalar("log_sigma_d", attention.sigma_d.ln())),
        fixed_sigma_d: Tensor::from(attention.sigma_d)
            .to_kind(Kind::Float)
            .to_device(p.device()),
    }
}

impl LearnedScalars {
    /// Coarse Sinkhorn dustbin score.
    pub fn coarse_dustbin(&self) -> Tensor {
        self.coarse_dustbin.shallow_clone()
    }

    /// Fine Sinkhorn dustbin score.
    pub fn fine_dustbin(&self) -> Tensor {
        self.fine_dustbin.shallow_clone()
    }

    /// `sigma_rs = exp(log_sigma_spatial)`.
    pub fn sigma_spatial(&self) -> Tensor {
        self.log_sigma_spatial.exp()
    }

    /// `tau = exp(log_temperature)`.
    pub fn temperature(&self) -> Tensor {
        self.log_temperature.exp()
    }

    /// `sigma_d`: `exp(log_sigma_d)` when learned, the configured constant otherwise.
    pub fn sigma_d(&self) -> Tensor {
        match &self.log_sigma_d {
            Some(log) => log.exp(),
            None => self.fixed_sigma_d.shallow_clone(),
        }
    }

    /// Whether `sigma_d` is a learned variable.
    pub fn learns_sigma_d(&self) -> bool {
        self.log_sigma_d.is_some()
    }

    /// The current values as numbers.
    pub fn values(&self) -> ScalarValues {
        let v = |t: Tensor| t.double_value(&[]);
        ScalarValues {
            coarse_dustbin: v(self.coarse_dustbin()),
            fine_dustbin: v(self.fine_dustbin()),
            sigma_spatial: v(self.sigma_spatial()),
            temperature: v(self.temperature()),
            sigma_d: v(self.sigma_d()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn initial_values_and_names() {
        let vs = nn::VarStore::new(Device::Cpu);
        let attention = AttentionConfig {
            learn_sigma_d: true,
            ..Default::default()
        };
        let scalars = learned_scalars(
            &(vs.root() / "scalars"),
            &ScalarsConfig::default(),
            &attention,
        );
        let values = scalars.values();
        approx::assert_relative_eq!(values.coarse_dustbin, 1.0, epsilon = 1e-6);
        approx::assert_relative_eq!(values.sigma_spatial, 0.5, epsilon = 1e-6);
        approx::assert_relative_eq!(values.temperature, 0.1, epsilon = 1e-6);
        approx::assert_relative_eq!(values.sigma_d, 0.2, epsilon = 1e-6);
        let mut names: Vec<String> = vs.variables().into_keys().collect();
        names.sort();
        assert_eq!(
            names,
            [
                "scalars.coarse_dustbin",
                "scalars.fine_dustbin",
                "scalars.log_sigma_d",
                "scalars.log_sigma_spatial",
                "scalars.log_temperature"
            ]
        );
    }

    #[test]
    fn fixed_sigma_d_is_no_variable() {
        let vs = nn::VarStore::new(Device::Cpu);
        let scalars = learned_scalars(
            &vs.root(),
            &ScalarsConfig::default(),
            &AttentionConfig::default(),
        );
        assert!(!scalars.learns_sigma_d());
        assert_eq!(vs.variables().len(), 4);
        approx::assert_relative_eq!(scalars.values().sigma_d, 0.2, epsilon = 1e-6);
    }
}
