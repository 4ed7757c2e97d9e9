//! The training configuration the embedded default model ([`anchorreg::default_model`])
//! was trained with, parsed.

use crate::TrainerError;
use crate::config::TrainConfig;

/// The training configuration of [`anchorreg::default_model`], from its
/// `train-config.toml`.
pub fn train_config() -> Result<TrainConfig, TrainerError> {
    toml::from_str(anchorreg::default_model::TRAIN_CONFIG).map_err(|e| TrainerError::Config {
        reason: format!("the embedded default model's train-config.toml: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_train_config_parses_and_matches_the_network() {
        let config = train_config().unwrap();
        let meta: serde_json::Value =
            serde_json::from_slice(anchorreg::default_model::METADATA).unwrap();
        assert_eq!(
            meta["config"]["attention"]["distance_embedding"].as_bool(),
            Some(config.components.distance_embedding)
        );
    }
}
