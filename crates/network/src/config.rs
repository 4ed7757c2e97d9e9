//! The network's configuration: every size, switch and initial value, serialised into each
//! checkpoint's metadata so that a checkpoint rebuilds the exact network it was written by.

use serde::{Deserialize, Serialize};

use crate::{NetworkError, Result};

/// Channels of the fine map (ResNet-18 `conv1`, 1/2 resolution).
pub const FINE_CHANNELS: i64 = 64;
/// Channels of the coarse map (ResNet-18 `layer1`, 1/4 resolution).
pub const COARSE_CHANNELS: i64 = 64;
/// Channels of `F_i`: the pooled fine map concatenated with the coarse map.
pub const FEATURE_CHANNELS: i64 = FINE_CHANNELS + COARSE_CHANNELS;

/// The whole network.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    /// The ResNet-18 stem.
    pub backbone: BackboneConfig,
    /// The anchor-aware self-attention.
    pub attention: AttentionConfig,
    /// The descriptor heads applied before matching.
    pub projection: ProjectionConfig,
    /// The GRU pose update block.
    pub pose_gru: PoseGruConfig,
    /// Initial values of the learned scalars.
    pub scalars: ScalarsConfig,
}

impl NetworkConfig {
    /// The configuration of the ablation `Ours-DE`: the anchor distance embedding switched off.
    pub fn without_distance_embedding() -> Self {
        let mut config = Self::default();
        config.attention.distance_embedding = false;
        config
    }

    /// Checks every field; the error names the first one out of range.
    pub fn validate(&self) -> Result<()> {
        let a = &self.attention;
        if a.embedding_dim < 2 || a.embedding_dim % 2 != 0 {
            return Err(invalid(
                "attention.embedding_dim",
                a.embedding_dim,
                "must be even and at least 2 (sin/cos pairs)",
            ));
        }
        if !(a.sigma_d.is_finite() && a.sigma_d > 0.0) {
            return Err(invalid(
                "attention.sigma_d",
                a.sigma_d,
                "must be finite and positive",
            ));
        }
        if let AttentionMode::Auto { max_softmax_tokens } = a.mode
            && max_softmax_tokens == 0
        {
            return Err(invalid(
                "attention.mode.max_softmax_tokens",
                max_softmax_tokens,
                "must be positive",
            ));
        }
        if self.projection.dim < 1 {
            return Err(invalid(
                "projection.dim",
                self.projection.dim,
                "must be positive",
            ));
        }
        let g = &self.pose_gru;
        if g.hidden_dim < 1 {
            return Err(invalid(
                "pose_gru.hidden_dim",
                g.hidden_dim,
                "must be positive",
            ));
        }
        if !(g.update_scale.is_finite() && g.update_scale > 0.0) {
            return Err(invalid(
                "pose_gru.update_scale",
                g.update_scale,
                "must be finite and positive",
            ));
        }
        if !(g.head_init_std.is_finite() && g.head_init_std >= 0.0) {
            return Err(invalid(
                "pose_gru.head_init_std",
                g.head_init_std,
                "must be finite and non-negative",
            ));
        }
        let s = &self.scalars;
        for (field, value) in [
            ("scalars.coarse_dustbin", s.coarse_dustbin),
            ("scalars.fine_dustbin", s.fine_dustbin),
        ] {
            if !value.is_finite() {
                return Err(invalid(field, value, "must be finite"));
            }
        }
        for (field, value) in [
            ("scalars.sigma_spatial", s.sigma_spatial),
            ("scalars.temperature", s.temperature),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(invalid(field, value, "must be finite and positive"));
            }
        }
        Ok(())
    }
}

fn invalid(
    field: &'static str,
    value: impl std::fmt::Display,
    reason: &'static str,
) -> NetworkError {
    NetworkError::InvalidConfig {
        field,
        value: value.to_string(),
        reason,
    }
}

/// The ResNet-18 stem (`conv1`, `bn1`, `maxpool`, `layer1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneConfig {
    /// Subtract the ImageNet mean and divide by its standard deviation (what torchvision
    /// weights expect) before `conv1`. Images enter in `[0, 1]`, RGB.
    pub imagenet_normalization: bool,
    /// Always normalise with the running statistics of the batch-norm layers, also when
    /// training (the usual choice with pretrained weights and small clips).
    pub freeze_batch_norm: bool,
}

impl Default for BackboneConfig {
    fn default() -> Self {
        Self {
            imagenet_normalization: true,
            freeze_batch_norm: false,
        }
    }
}

/// Which attention kernel evaluates `softmax(e_pq)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionMode {
    /// Exact row-wise softmax (the paper), evaluated over chunks of queries; memory
    /// `chunk x L` in the forward pass and `P x L` kept for the backward of `P` queries.
    Softmax,
    /// Linear attention with the `elu(x) + 1` feature map (LoFTR); memory linear in the
    /// token count.
    Linear,
    /// Exact softmax up to `max_softmax_tokens` tokens per frame, linear above.
    Auto {
        /// Largest token set evaluated exactly.
        max_softmax_tokens: usize,
    },
}

impl AttentionMode {
    /// Whether a set of `tokens` tokens is evaluated with the exact softmax.
    pub fn uses_softmax(&self, tokens: usize) -> bool {
        match *self {
            Self::Softmax => true,
            Self::Linear => false,
            Self::Auto { max_softmax_tokens } => tokens <= max_softmax_tokens,
        }
    }
}

/// The anchor-aware self-attention producing `Z_i` at 1/2 resolution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttentionConfig {
    /// Use the anchor point distance embedding `r_p` (off: the ablation `Ours-DE`).
    pub distance_embedding: bool,
    /// Length of the sinusoidal encoding `r_p` (even).
    pub embedding_dim: i64,
    /// `sigma_d` in metres: the encoding is applied to `rho_p / sigma_d`.
    pub sigma_d: f64,
    /// Learn `sigma_d` (stored as `scalars.log_sigma_d`) instead of fixing it.
    pub learn_sigma_d: bool,
    /// Exact or linear attention.
    pub mode: AttentionMode,
    /// Add the input to the attention output (`Z = X + A(X)`).
    pub residual: bool,
}

impl Default for AttentionConfig {
    fn default() -> Self {
        Self {
            distance_embedding: true,
            embedding_dim: 64,
            sigma_d: 0.2,
            learn_sigma_d: false,
            mode: AttentionMode::Softmax,
            residual: true,
        }
    }
}

/// The descriptor heads: a 1x1 convolution followed by L2 normalisation over channels,
/// one for the coarse map `F_i` and one for the fine map `Z_i`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProjectionConfig {
    /// Apply the heads; when off the descriptors are the raw features.
    pub enabled: bool,
    /// Output channels of both heads.
    pub dim: i64,
}

impl Default for ProjectionConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dim: FEATURE_CHANNELS,
        }
    }
}

/// The GRU pose update block.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseGruConfig {
    /// Size of the hidden state kept per frame pair.
    pub hidden_dim: i64,
    /// Factor applied to the head's output twist.
    pub update_scale: f64,
    /// Standard deviation of the last head layer's initial weights (small: first updates
    /// are close to zero).
    pub head_init_std: f64,
}

impl Default for PoseGruConfig {
    fn default() -> Self {
        Self {
            hidden_dim: 128,
            update_scale: 0.1,
            head_init_std: 1e-3,
        }
    }
}

/// Initial values of the learned scalars of the method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScalarsConfig {
    /// Sinkhorn dustbin score of the coarse (anchor) matching.
    pub coarse_dustbin: f64,
    /// Sinkhorn dustbin score of the pixel-level matching.
    pub fine_dustbin: f64,
    /// `sigma_rs` of the spatial-coherence cost, metres (stored as its logarithm).
    pub sigma_spatial: f64,
    /// Softmax temperature dividing descriptor dot products (stored as its logarithm).
    pub temperature: f64,
}

impl Default for ScalarsConfig {
    fn default() -> Self {
        Self {
            coarse_dustbin: 1.0,
            fine_dustbin: 1.0,
            sigma_spatial: 0.5,
            temperature: 0.1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_json() {
        let config = NetworkConfig::default();
        config.validate().unwrap();
        let text = serde_json::to_string(&config).unwrap();
        let back: NetworkConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, config);
    }

    #[test]
    fn odd_embedding_dim_is_rejected_by_name() {
        let mut config = NetworkConfig::default();
        config.attention.embedding_dim = 7;
        match config.validate() {
            Err(NetworkError::InvalidConfig { field, .. }) => {
                assert_eq!(field, "attention.embedding_dim")
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn non_positive_sigma_is_rejected() {
        let mut config = NetworkConfig::default();
        config.scalars.sigma_spatial = 0.0;
        assert!(matches!(
            config.validate(),
            Err(NetworkError::InvalidConfig {
                field: "scalars.sigma_spatial",
                ..
            })
        ));
    }

    #[test]
    fn auto_mode_switches_at_the_threshold() {
        let mode = AttentionMode::Auto {
            max_softmax_tokens: 4,
        };
        assert!(mode.uses_softmax(4));
        assert!(!mode.uses_softmax(5));
        assert!(AttentionMode::Softmax.uses_softmax(1 << 20));
        assert!(!AttentionMode::Linear.uses_softmax(1));
    }
}
