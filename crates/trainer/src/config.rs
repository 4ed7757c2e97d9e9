//! The training configuration: the paper's defaults, a CPU preset, ablation switches and
//! the baseline modes, read from and written to TOML.

use std::path::Path;

use anchorreg::pipeline::inner::PoseUpdateForm;
use serde::{Deserialize, Serialize};

use crate::TrainerError;

/// Which method is trained: the paper's, or one of the SyncMatch-style baselines of its
/// comparison (paper, "Adding Modules to Other Methods").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The paper's method, with the components enabled in [`Components`].
    Ours,
    /// SyncMatch: nearest-neighbour matches with Lowe-ratio weights, weighted Procrustes
    /// on randomized subsets, synchronization, registration loss.
    SyncMatch,
    /// SyncMatch with its pose block replaced by the GRU + synchronization block.
    SyncMatchPe,
    /// SyncMatch with the geometric (Sampson) cost added to its matching.
    SyncMatchGc,
    /// SyncMatch with the distance embedding and the spatial-coherence cost, using about
    /// 50 ground-truth anchors (only the inner iteration runs).
    SyncMatchDeSc,
}

/// One switch per paper component, for the ablation table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Components {
    /// Anchor point distance embedding in the attention (DE).
    pub distance_embedding: bool,
    /// Spatial-coherence cost in the pixel matching (SC).
    pub spatial_coherence: bool,
    /// Geometric (Sampson) cost in the pixel matching (GC).
    pub geometric_cost: bool,
    /// The pose block: GRU update + synchronization (PE). Off: weighted Kabsch only.
    pub pose_block: bool,
}

impl Components {
    /// Every component on.
    pub const ALL: Components = Components {
        distance_embedding: true,
        spatial_coherence: true,
        geometric_cost: true,
        pose_block: true,
    };
}

/// Input data and clip sampling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Dataset directory; `None` renders synthetic scenes into `synthetic_dir`.
    pub dataset: Option<String>,
    /// Where synthetic training scenes are rendered (and reused when present).
    pub synthetic_dir: String,
    /// Number of synthetic scenes rendered for training.
    pub synthetic_scenes: usize,
    /// Frames per synthetic scene.
    pub synthetic_frames: usize,
    /// Views per training clip (paper: 6).
    pub views: usize,
    /// Frames between consecutive views of a clip (paper: 20).
    pub frame_gap: usize,
    /// Square input size in pixels after centre crop and resize (paper: 256).
    pub image_size: u32,
    /// Depth beyond this range (metres) is treated as invalid.
    pub max_depth: f32,
    /// Training sources mixed by weight (see [`SourceConfig`]). Empty: one source, the
    /// `dataset` directory or else the synthetic scenes, `frame_gap` apart.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sources: Vec<SourceConfig>,
    /// Augmentation of every training frame (none when absent; validation frames are
    /// never augmented).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub augmentation: Option<anchorreg_rgbd::augment::Augmentation>,
    /// Where validation clips come from: a real sequence with ground truth (read for the
    /// validation metrics only). Absent: held-out synthetic scenes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<SourceConfig>,
}

/// One source of training (or validation) clips.
///
/// A source names a dataset directory (`path`), or an optional data set kept beside the
/// checkout by name (`optional`, resolved by `anchorreg_rgbd::samples`), or neither: the
/// synthetic scenes of `data.synthetic_*`. Training opens a dataset without its poses,
/// so no ground truth is ever read; its frame gap is fixed here from the source's frame
/// rate and typical motion, never from the ground truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceConfig {
    /// A name for messages.
    pub name: String,
    /// A dataset directory (any layout the loaders detect).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// An optional data set beside the checkout, by name (e.g. `tum-fr1-rpy`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optional: Option<String>,
    /// Frame positions `[start, end)` of each of the source's sequences used (all when
    /// absent): the split between training and validation frames of one video.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<[usize; 2]>,
    /// Frames between consecutive views of a clip.
    pub frame_gap: usize,
    /// Share of the training steps, relative to the other sources' weights.
    pub weight: f64,
}

impl SourceConfig {
    /// Checks the source's own fields; `field` is its place in the file for messages.
    fn validate(&self, field: &str) -> Result<(), TrainerError> {
        let bad = |reason: String| Err(TrainerError::Config { reason });
        if self.path.is_some() && self.optional.is_some() {
            return bad(format!(
                "{field} ({}) names both a path and an optional data set; choose one",
                self.name
            ));
        }
        if self.frame_gap == 0 {
            return bad(format!(
                "{field}.frame_gap ({}) must be positive",
                self.name
            ));
        }
        if !(self.weight.is_finite() && self.weight > 0.0) {
            return bad(format!(
                "{field}.weight ({}) must be positive, got {}",
                self.name, self.weight
            ));
        }
        if let Some([start, end]) = self.frames
            && start >= end
        {
            return bad(format!(
                "{field}.frames ({}) [{start}, {end}) is empty",
                self.name
            ));
        }
        Ok(())
    }
}

/// The matching and pose-refinement iterations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Outer iterations (anchor learning + inner loop) per batch (paper: 3).
    pub outer_iterations: usize,
    /// Inner iterations (pixel matching + pose update) per outer iteration (paper: 20).
    pub inner_iterations: usize,
    /// Training steps of anchor learning only, before pixel matching and pose estimation
    /// join in (the paper's warm-up).
    pub anchor_warmup_steps: usize,
    /// Universe size of the multi-matching factorization.
    pub universe_size: usize,
    /// Anchors kept per clip (paper: about 50).
    pub max_anchors: usize,
    /// Side of the square matching window around each anchor, in fine pixels.
    pub window: usize,
    /// Sinkhorn iterations of the coarse matching.
    pub coarse_sinkhorn_iterations: usize,
    /// Sinkhorn iterations of the pixel matching.
    pub fine_sinkhorn_iterations: usize,
    /// The Sampson error (px^2) is divided by the square of this before it enters the
    /// pixel-matching score as `gamma`.
    pub geometric_scale_px: f64,
    /// Weight decay of the per-iteration registration loss: `decay^(T - t)`.
    pub loss_decay: f64,
    /// Weight of the cycle-consistency loss.
    pub cycle_weight: f64,
    /// Random probe vectors of the stochastic cycle-consistency estimate (0: exact).
    pub cycle_probes: usize,
    /// The attention kernel of `Z` (paper: the exact softmax). A configuration without
    /// the field was written before it existed and means `auto`, the kernel it trained.
    #[serde(default = "AttentionKernel::before_the_field")]
    pub attention: AttentionKernel,
    /// Where the GRU's update is applied (paper: the running pose). A configuration without
    /// the field was written before it existed and means `kabsch_retraction`.
    #[serde(default = "pose_update_before_the_field")]
    pub pose_update: PoseUpdateForm,
    /// How anchors are selected, located and refined (`[pipeline.anchors]`). A
    /// configuration without the table was written before it existed and means
    /// [`AnchorConfig::before_the_field`], the form it trained with.
    #[serde(default = "AnchorConfig::before_the_field")]
    pub anchors: AnchorConfig,
}

/// The anchors of a clip (paper, Anchor Point Learning / Matching).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorConfig {
    /// Views an anchor must be seen in with depth: 0 means every view of the clip (paper:
    /// "visible in every view"); at least 2 either way.
    pub min_views: usize,
    /// Locate each anchor at the fine pixel of its coarse cell that its upsampled
    /// descriptor matches best (paper: "up-sample the feature map and correspondences");
    /// `false`: the cell's centre.
    pub upsampled: bool,
    /// Refine the poses of views `1..` together with the anchor locations by reprojection
    /// error (bundle adjustment); `false`: the locations only, poses fixed.
    pub refine_poses: bool,
}

impl AnchorConfig {
    /// The CPU and real-video presets' anchors: seen in two views, at the cell centres,
    /// locations and poses refined by reprojection error. Of the paper's three parts only
    /// the pose refinement improved the validation poses measured with the others on
    /// (docs/method.md, "Anchors as the paper").
    pub fn measured() -> Self {
        Self {
            min_views: 2,
            upsampled: false,
            refine_poses: true,
        }
    }

    /// The paper's anchors: visible in every view, located by upsampled matching,
    /// locations and poses refined by reprojection error.
    pub fn paper() -> Self {
        Self {
            min_views: 0,
            upsampled: true,
            refine_poses: true,
        }
    }

    /// What a configuration without the table means: two views, cell centres, the
    /// locations refined with the poses fixed.
    pub fn before_the_field() -> Self {
        Self {
            min_views: 2,
            upsampled: false,
            refine_poses: false,
        }
    }
}

/// What a configuration without `pipeline.pose_update` means: the form it trained with.
fn pose_update_before_the_field() -> PoseUpdateForm {
    PoseUpdateForm::KabschRetraction
}

/// Which kernel evaluates the anchor-aware attention during training (the network's
/// [`anchorreg_network::AttentionMode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionKernel {
    /// The paper's softmax at every resolution, computed for the pixels the windows read.
    Softmax,
    /// LoFTR's linear attention (`elu + 1` feature maps) over the full map.
    Linear,
    /// Exact softmax up to 1024 tokens a frame, linear above: the kernel of runs and
    /// models trained before the field existed (the default model among them).
    Auto,
}

impl AttentionKernel {
    /// What a configuration without the field means.
    fn before_the_field() -> Self {
        Self::Auto
    }

    /// The network's attention mode for this kernel.
    pub fn mode(self) -> anchorreg_network::AttentionMode {
        use anchorreg_network::AttentionMode;
        match self {
            Self::Softmax => AttentionMode::Softmax,
            Self::Linear => AttentionMode::Linear,
            Self::Auto => AttentionMode::Auto {
                max_softmax_tokens: 1024,
            },
        }
    }
}

/// Optimizer, schedule and bookkeeping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Adam learning rate (paper: 5e-4).
    pub learning_rate: f64,
    /// Adam betas (paper: 0.9, 0.99).
    pub betas: [f64; 2],
    /// Adam epsilon.
    pub epsilon: f64,
    /// Gradient-norm clip (0: none).
    pub grad_clip: f64,
    /// Training steps.
    pub steps: usize,
    /// Validate every this many steps.
    pub validate_every: usize,
    /// Write a checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Seed of every random choice of the run.
    pub seed: u64,
    /// Network weights (`network.safetensors` of a checkpoint or model directory, or the
    /// directory) a fresh run starts from instead of the seeded initialization; the
    /// optimizer starts fresh. Absent: the seeded initialization.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_weights: Option<String>,
    /// Keep the backbone (the ResNet stem: `conv1`, `bn1`, `layer1`) as it starts, its
    /// weights and its batch-norm statistics: only the attention, the heads, the learned
    /// scalars and the pose GRU train. Beyond the paper, for fine-tuning a warm-started
    /// network on little real video (docs/method.md, "Training on real video").
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub freeze_backbone: bool,
    /// Keep the backbone's batch-norm statistics (running mean and variance) as they start
    /// while its weights train: the usual way to fine-tune a convolutional stem on one clip
    /// a step, whose few images make noisy statistics. Implied by `freeze_backbone`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub freeze_batch_norm: bool,
    /// Backbone weights (`network.safetensors` of a checkpoint or model directory, or the
    /// directory) loaded over the initial ones when a fresh run starts, or over the
    /// checkpoint's when a resume amends the backbone (`train --amend-backbone`). Absent:
    /// the backbone as initialized.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backbone_weights: Option<String>,
    /// A cosine decay of the learning rate (absent: the paper's constant rate). Like
    /// `steps`, it may change when a run resumes (the change is recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning_rate_decay: Option<LearningRateDecay>,
}

/// A cosine decay of Adam's learning rate from `optim.learning_rate` `lr_0` at
/// `start_step` to `final_learning_rate` `lr_1` at `end_step`, constant outside:
///
/// ```text
/// lr(s) = lr_1 + (lr_0 - lr_1) (1 + cos(pi (s - start) / (end - start))) / 2,  start <= s <= end
/// ```
///
/// Beyond the paper (a constant 5e-4 over batches of clips): a run here trains one clip a
/// step, so its gradients are noisier, and a decaying rate lets it settle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningRateDecay {
    /// The last step at the full rate.
    pub start_step: usize,
    /// The first step at the final rate.
    pub end_step: usize,
    /// The rate from `end_step` on.
    pub final_learning_rate: f64,
}

impl OptimConfig {
    /// The learning rate of step `step` (0-based).
    ///
    /// ```
    /// # use anchorreg_trainer::config::{LearningRateDecay, TrainConfig};
    /// # use approx::assert_relative_eq;
    /// let mut optim = TrainConfig::paper().optim;
    /// optim.learning_rate_decay = Some(LearningRateDecay {
    ///     start_step: 100,
    ///     end_step: 300,
    ///     final_learning_rate: 1e-4,
    /// });
    /// assert_relative_eq!(optim.learning_rate_at(50), 5e-4);
    /// assert_relative_eq!(optim.learning_rate_at(200), 3e-4, epsilon = 1e-12);
    /// assert_relative_eq!(optim.learning_rate_at(1000), 1e-4);
    /// ```
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        let Some(decay) = self.learning_rate_decay else {
            return self.learning_rate;
        };
        if step <= decay.start_step {
            return self.learning_rate;
        }
        if step >= decay.end_step {
            return decay.final_learning_rate;
        }
        let progress =
            (step - decay.start_step) as f64 / (decay.end_step - decay.start_step) as f64;
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        decay.final_learning_rate + (self.learning_rate - decay.final_learning_rate) * cosine
    }
}

/// A whole training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The method trained.
    pub method: Method,
    /// The components of the paper's method that are on.
    pub components: Components,
    /// Data.
    pub data: DataConfig,
    /// Matching and pose refinement.
    pub pipeline: PipelineConfig,
    /// Optimizer and schedule.
    pub optim: OptimConfig,
}

impl TrainConfig {
    /// The paper's settings: 6 views 20 frames apart at 256x256, Adam with learning rate
    /// 5e-4 and betas (0.9, 0.99), 3 outer and 20 inner iterations.
    pub fn paper() -> Self {
        Self {
            method: Method::Ours,
            components: Components::ALL,
            data: DataConfig {
                dataset: None,
                synthetic_dir: "out/synthetic-train".into(),
                synthetic_scenes: 64,
                synthetic_frames: 200,
                views: 6,
                frame_gap: 20,
                image_size: 256,
                max_depth: 6.0,
                sources: Vec::new(),
                augmentation: None,
                validation: None,
            },
            pipeline: PipelineConfig {
                outer_iterations: 3,
                inner_iterations: 20,
                anchor_warmup_steps: 200,
                universe_size: 64,
                max_anchors: 50,
                window: 7,
                geometric_scale_px: 2.0,
                coarse_sinkhorn_iterations: 100,
                fine_sinkhorn_iterations: 50,
                loss_decay: 0.8,
                cycle_weight: 0.1,
                cycle_probes: 0,
                attention: AttentionKernel::Softmax,
                pose_update: PoseUpdateForm::KabschRetraction,
                anchors: AnchorConfig::paper(),
            },
            optim: OptimConfig {
                learning_rate: 5e-4,
                betas: [0.9, 0.99],
                epsilon: 1e-8,
                grad_clip: 1.0,
                steps: 100_000,
                validate_every: 1000,
                checkpoint_every: 1000,
                seed: 0,
                initial_weights: None,
                freeze_backbone: false,
                freeze_batch_norm: false,
                backbone_weights: None,
                learning_rate_decay: None,
            },
        }
    }

    /// The CPU preset shrunk until a step takes well under a second in the dev profile,
    /// every component still on, for smoke tests and examples: 3 views of 64x64 from 2
    /// in-memory scenes of 20 frames, 2 inner iterations, at most 12 anchors.
    pub fn tiny() -> Self {
        let mut config = Self::cpu();
        config.data.image_size = 64;
        config.data.views = 3;
        config.data.frame_gap = 8;
        config.data.synthetic_scenes = 2;
        config.data.synthetic_frames = 20;
        config.data.synthetic_dir = "/nonexistent/anchorreg-test-synthetic".into();
        config.pipeline.inner_iterations = 2;
        config.pipeline.coarse_sinkhorn_iterations = 20;
        config.pipeline.fine_sinkhorn_iterations = 10;
        config.pipeline.max_anchors = 12;
        config.pipeline.universe_size = 32;
        config
    }

    /// A preset that trains on 2 CPU cores within an hour, with every component still
    /// active: 3 views at 128x128, one outer and 4 inner iterations, fewer Sinkhorn
    /// iterations, the stochastic cycle loss.
    pub fn cpu() -> Self {
        let mut config = Self::paper();
        config.data.synthetic_scenes = 24;
        config.data.synthetic_frames = 120;
        config.data.views = 3;
        config.data.image_size = 128;
        config.pipeline.outer_iterations = 1;
        config.pipeline.inner_iterations = 4;
        config.pipeline.anchor_warmup_steps = 50;
        config.pipeline.universe_size = 64;
        config.pipeline.max_anchors = 32;
        config.pipeline.window = 5;
        config.pipeline.coarse_sinkhorn_iterations = 30;
        config.pipeline.fine_sinkhorn_iterations = 20;
        config.pipeline.cycle_probes = 8;
        config.pipeline.anchors = AnchorConfig::measured();
        config.optim.steps = 1500;
        config.optim.validate_every = 100;
        config.optim.checkpoint_every = 100;
        config
    }

    /// Checks ranges the pipeline relies on.
    pub fn validate(&self) -> Result<(), TrainerError> {
        let bad = |reason: String| Err(TrainerError::Config { reason });
        if self.data.views < 2 {
            return bad(format!(
                "data.views must be at least 2, got {}",
                self.data.views
            ));
        }
        if self.data.frame_gap == 0 {
            return bad("data.frame_gap must be positive".into());
        }
        for (k, source) in self.data.sources.iter().enumerate() {
            source.validate(&format!("data.sources[{k}]"))?;
        }
        if let Some(source) = &self.data.validation {
            source.validate("data.validation")?;
        }
        if let Some(augmentation) = &self.data.augmentation {
            augmentation.validate().map_err(|e| TrainerError::Config {
                reason: format!("data.augmentation: {e}"),
            })?;
        }
        if self.data.image_size < 32 || !self.data.image_size.is_multiple_of(16) {
            return bad(format!(
                "data.image_size must be a multiple of 16 and at least 32, got {}",
                self.data.image_size
            ));
        }
        if self.pipeline.inner_iterations == 0 || self.pipeline.outer_iterations == 0 {
            return bad("pipeline.inner_iterations and outer_iterations must be positive".into());
        }
        if self.pipeline.window.is_multiple_of(2) {
            return bad(format!(
                "pipeline.window must be odd, got {}",
                self.pipeline.window
            ));
        }
        if !(self.pipeline.loss_decay > 0.0 && self.pipeline.loss_decay <= 1.0) {
            return bad(format!(
                "pipeline.loss_decay must lie in (0, 1], got {}",
                self.pipeline.loss_decay
            ));
        }
        if !(self.optim.learning_rate > 0.0 && self.optim.learning_rate.is_finite()) {
            return bad(format!(
                "optim.learning_rate must be positive, got {}",
                self.optim.learning_rate
            ));
        }
        if let Some(decay) = self.optim.learning_rate_decay {
            if decay.end_step <= decay.start_step {
                return bad(format!(
                    "optim.learning_rate_decay.end_step ({}) must exceed start_step ({})",
                    decay.end_step, decay.start_step
                ));
            }
            let rate = decay.final_learning_rate;
            if !(rate > 0.0 && rate <= self.optim.learning_rate) {
                return bad(format!(
                    "optim.learning_rate_decay.final_learning_rate must lie in (0, \
                     learning_rate = {}], got {rate}",
                    self.optim.learning_rate
                ));
            }
        }
        if self.optim.betas.iter().any(|b| !(0.0..1.0).contains(b)) {
            return bad(format!(
                "optim.betas must lie in [0, 1), got {:?}",
                self.optim.betas
            ));
        }
        Ok(())
    }

    /// Reads and validates a TOML file.
    pub fn from_toml_file(path: &Path) -> Result<Self, TrainerError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrainerError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let config: Self = toml::from_str(&text).map_err(|e| TrainerError::Config {
            reason: format!("{}: {e}", path.display()),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a TrainConfig always serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_round_trip_through_toml() {
        for config in [TrainConfig::paper(), TrainConfig::cpu()] {
            config.validate().unwrap();
            let back: TrainConfig = toml::from_str(&config.to_toml()).unwrap();
            assert_eq!(back, config);
        }
    }

    #[test]
    fn the_cpu_preset_keeps_every_component_active() {
        let cpu = TrainConfig::cpu();
        assert_eq!(cpu.components, Components::ALL);
        assert!(cpu.data.views >= 3);
        assert!(cpu.pipeline.inner_iterations >= 2);
    }

    #[test]
    fn the_paper_preset_has_the_paper_settings() {
        let paper = TrainConfig::paper();
        assert_eq!(
            (
                paper.data.views,
                paper.data.frame_gap,
                paper.data.image_size
            ),
            (6, 20, 256)
        );
        assert_eq!(
            (
                paper.pipeline.outer_iterations,
                paper.pipeline.inner_iterations
            ),
            (3, 20)
        );
        assert_eq!(paper.optim.learning_rate, 5e-4);
        assert_eq!(paper.optim.betas, [0.9, 0.99]);
    }

    #[test]
    fn out_of_range_values_are_rejected_with_the_field_name() {
        let mut config = TrainConfig::cpu();
        config.pipeline.window = 4;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("pipeline.window"), "{err}");
        let mut config = TrainConfig::cpu();
        config.data.views = 1;
        assert!(
            config
                .validate()
                .unwrap_err()
                .to_string()
                .contains("data.views")
        );
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let text = TrainConfig::cpu()
            .to_toml()
            .replace("[optim]", "[optim]\nlearning_rat = 1.0");
        assert!(toml::from_str::<TrainConfig>(&text).is_err());
    }
}
