//! One training step of `config.method` (the paper's method, or a baseline, through
//! [`crate::baselines::forward`]): forward, backward through the tape, the NaN/inf guard,
//! gradient-norm clipping and the Adam update.
//!
//! Every random choice of step `s` derives from the run's seed and `s` (libtorch is
//! reseeded with [`step_seed`] before the forward pass; the anchor extraction takes
//! `seed ^ s`), and the clip is a function of `s` too, so a run resumed at step `s` from a
//! checkpoint computes exactly what the uninterrupted run computes.
//!
//! A step whose loss or gradient holds a NaN or infinity is logged with the reason and
//! skipped: the parameters and Adam's moments stay as they were; the step counter moves
//! on (the next step takes the next clip). A kernel that rejects a degenerate clip skips
//! the step the same way, and so does a clip past the anchor warm-up in which every pair
//! failed ([`TrainerError::EveryPairFailed`]): it is not trained on the cycle loss alone.
//! What the forward pass left out without failing (pairs, windows, anchors, fallbacks)
//! is counted in the record's `left_out`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anchorreg_network::{FeatureNetwork, NetworkConfig};
use tch::{Device, Kind, Tensor};

use super::checkpoint::{self, TrainState, first_non_finite};
use super::log::{StepRecord, StepSeconds, finite};
use crate::adam::Adam;
use crate::baselines::forward;
use crate::config::TrainConfig;
use crate::pipeline::SkipCounts;
use crate::{TrainerError, pipeline};
use anchorreg::bridge::Tape;
use anchorreg::pipeline::clip::PreparedClip;

/// The libtorch seed of training step `step` of a run seeded with `seed`.
pub fn step_seed(seed: u64, step: usize) -> i64 {
    let mixed = seed
        ^ (step as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15);
    (mixed >> 1) as i64
}

/// The network configuration a training configuration asks for (the ablation switch of
/// the distance embedding, the attention kernel).
pub fn network_config(config: &TrainConfig) -> NetworkConfig {
    let mut network = if config.components.distance_embedding {
        NetworkConfig::default()
    } else {
        NetworkConfig::without_distance_embedding()
    };
    network.attention.mode = config.pipeline.attention.mode();
    // A frozen backbone keeps its batch-norm statistics too, not only its weights.
    network.backbone.freeze_batch_norm |=
        config.optim.freeze_backbone || config.optim.freeze_batch_norm;
    network
}

/// The prefix of the backbone's variable names (torchvision's, under `backbone.`).
const BACKBONE_PREFIX: &str = "backbone.";

/// Takes the backbone's variables out of the gradient (`optim.freeze_backbone`): autograd
/// then records nothing of the stem, so its backward pass is not run at all.
fn freeze_backbone(net: &FeatureNetwork) {
    for (name, variable) in net.var_store().variables() {
        if name.starts_with(BACKBONE_PREFIX) {
            let _ = variable.set_requires_grad(false);
        }
    }
}

/// The network, the optimizer and the step counter of a run.
pub struct Trainer {
    config: TrainConfig,
    net: FeatureNetwork,
    optimizer: Adam,
    state: TrainState,
    /// The trainable variables, sorted by name (the order fixes the gradient sums).
    params: Vec<(String, Tensor)>,
}

fn trainable(net: &FeatureNetwork) -> Vec<(String, Tensor)> {
    let mut params: Vec<(String, Tensor)> = net
        .var_store()
        .variables()
        .into_iter()
        .filter(|(_, t)| t.requires_grad())
        .collect();
    params.sort_by(|a, b| a.0.cmp(&b.0));
    params
}

/// What a resume may change beside `optim.steps` and `optim.learning_rate_decay`
/// (each change is recorded in the run's `amendments.jsonl`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Amendable {
    /// The `[pipeline]` table: the method's iteration counts, anchors, kernels.
    pub pipeline: bool,
    /// `data.sources`: the training mixture (sources, their frame ranges, gaps and
    /// weights). The validation source stays, so the validation curve stays one series.
    pub sources: bool,
    /// `optim.freeze_backbone`, `optim.freeze_batch_norm` and `optim.backbone_weights`: the
    /// backbone (or its batch-norm statistics alone) is frozen, or trains again, from the
    /// resume on, and a newly named `backbone_weights` replaces the checkpoint's backbone;
    /// a frozen backbone's Adam moments are dropped (they start from zero when it trains
    /// again).
    pub backbone: bool,
}

impl Trainer {
    /// A fresh run at step 0: the network initialised from `config.optim.seed`.
    pub fn new(config: &TrainConfig, device: Device) -> Result<Self, TrainerError> {
        Self::fresh(config, device, true)
    }

    /// A run at step 0; the initial weights are read only when `initial_weights` (a
    /// resumed run overwrites every parameter, so it does not need them).
    fn fresh(
        config: &TrainConfig,
        device: Device,
        initial_weights: bool,
    ) -> Result<Self, TrainerError> {
        config.validate()?;
        let mut net =
            FeatureNetwork::with_seed(&network_config(config), device, config.optim.seed)?;
        if let Some(path) = config
            .optim
            .initial_weights
            .as_ref()
            .filter(|_| initial_weights)
        {
            net.load_weights_any_kernel(checkpoint::weights_file(Path::new(path)))?;
            if let Some(backbone) = &config.optim.backbone_weights {
                net.load_backbone_weights(checkpoint::weights_file(Path::new(backbone)))?;
            }
        }
        if config.optim.freeze_backbone {
            freeze_backbone(&net);
        }
        let o = &config.optim;
        Ok(Self {
            params: trainable(&net),
            net,
            optimizer: Adam::new(o.learning_rate, o.betas, o.epsilon),
            state: TrainState {
                step: 0,
                skipped: 0,
                config: config.clone(),
            },
            config: config.clone(),
        })
    }

    /// Resumes from the checkpoint directory `dir` with `config` (whose fields other than
    /// `optim.steps` and `optim.learning_rate_decay` must equal the checkpoint's; the
    /// error names the first that differs).
    pub fn from_checkpoint(
        dir: &Path,
        config: &TrainConfig,
        device: Device,
    ) -> Result<Self, TrainerError> {
        Self::from_checkpoint_amended(dir, config, device, Amendable::default())
    }

    /// As [`Self::from_checkpoint`]; the parts of the configuration that `amendable` names
    /// may also differ from the checkpoint's (none of them shapes a parameter or the
    /// optimizer state), so a run can go on with a changed method or training mixture.
    /// The rest of the data table (views, size, augmentation, validation), the network,
    /// components and optimizer must still match.
    pub fn from_checkpoint_amended(
        dir: &Path,
        config: &TrainConfig,
        device: Device,
        amendable: Amendable,
    ) -> Result<Self, TrainerError> {
        let stored = checkpoint::read_state(dir)?;
        let mut expected = stored.config.clone();
        expected.optim.steps = config.optim.steps;
        expected.optim.learning_rate_decay = config.optim.learning_rate_decay;
        if amendable.pipeline {
            expected.pipeline = config.pipeline.clone();
        }
        if amendable.sources {
            expected.data.sources = config.data.sources.clone();
        }
        if amendable.backbone {
            expected.optim.freeze_backbone = config.optim.freeze_backbone;
            expected.optim.freeze_batch_norm = config.optim.freeze_batch_norm;
            expected.optim.backbone_weights = config.optim.backbone_weights.clone();
        }
        if &expected != config {
            let a = toml::Value::try_from(&expected).ok();
            let b = toml::Value::try_from(config).ok();
            let field =
                first_differing_key("", a.as_ref(), b.as_ref()).unwrap_or_else(|| "config".into());
            return Err(TrainerError::Config {
                reason: format!(
                    "{} was written with a different configuration (first difference: {field})",
                    dir.display()
                ),
            });
        }
        // The network as stored, with the backbone frozen (its batch norms too) when the
        // configuration now says so.
        let mut build = stored.config.clone();
        build.optim.freeze_backbone = config.optim.freeze_backbone;
        build.optim.freeze_batch_norm = config.optim.freeze_batch_norm;
        let mut trainer = Self::fresh(&build, device, false)?;
        let (mut optimizer, state) = checkpoint::load(dir, &mut trainer.net, config)?;
        if config.optim.backbone_weights != stored.config.optim.backbone_weights
            && let Some(backbone) = &config.optim.backbone_weights
        {
            trainer
                .net
                .load_backbone_weights(checkpoint::weights_file(Path::new(backbone)))?;
        }
        if config.optim.freeze_backbone {
            optimizer.retain(|name| !name.starts_with(BACKBONE_PREFIX));
        }
        trainer.optimizer = optimizer;
        trainer.state = TrainState {
            config: config.clone(),
            ..state
        };
        trainer.config = config.clone();
        trainer.params = trainable(&trainer.net);
        Ok(trainer)
    }

    /// The next step to run (steps `0..step` are done).
    pub fn step(&self) -> usize {
        self.state.step
    }

    /// Steps skipped so far.
    pub fn skipped(&self) -> usize {
        self.state.skipped
    }

    /// The network being trained.
    pub fn network(&self) -> &FeatureNetwork {
        &self.net
    }

    /// The run's configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The trainable parameters by name, sorted by name.
    pub fn parameters(&self) -> &[(String, Tensor)] {
        &self.params
    }

    /// Writes a checkpoint of the current step into `run_dir` (refused when a parameter is
    /// not finite).
    pub fn save_checkpoint(&self, run_dir: &Path) -> Result<PathBuf, TrainerError> {
        checkpoint::save(run_dir, &self.net, &self.optimizer, &self.state)
    }

    /// Runs one training step on `clip`.
    pub fn train_step(&mut self, clip: &PreparedClip) -> Result<StepRecord, TrainerError> {
        self.train_step_with(clip, |_| {})
    }

    /// [`Trainer::train_step`] with `inspect` applied to the raw gradients (aligned with
    /// [`Trainer::parameters`]) before the guard and the clipping; for fault-injection
    /// tests and gradient diagnostics.
    pub fn train_step_with(
        &mut self,
        clip: &PreparedClip,
        inspect: impl FnOnce(&mut [Tensor]),
    ) -> Result<StepRecord, TrainerError> {
        let step = self.state.step;
        let clock = Instant::now();
        tch::manual_seed(step_seed(self.config.optim.seed, step));
        let mut record = StepRecord {
            step,
            loss: None,
            cycle: None,
            registration: None,
            anchors: 0,
            anchor_cycle_error: None,
            grad_norm: None,
            clipped: false,
            skipped: None,
            left_out: SkipCounts::default(),
            source: None,
            learning_rate: Some(self.config.optim.learning_rate_at(step)),
            seconds: StepSeconds::default(),
        };
        let outcome = self.forward_backward(clip, step, &mut record, inspect);
        match outcome {
            Ok(()) => {}
            Err(TrainerError::NonFinite { what }) => record.skipped = Some(what),
            Err(TrainerError::Kernel { op, reason }) => {
                record.skipped = Some(format!("kernel {op}: {reason}"))
            }
            Err(e) if e.is_method_failure() => record.skipped = Some(e.to_string()),
            Err(e) => return Err(e),
        }
        if record.skipped.is_some() {
            self.state.skipped += 1;
        }
        self.state.step += 1;
        record.seconds.total = clock.elapsed().as_secs_f64();
        Ok(record)
    }

    fn forward_backward(
        &mut self,
        clip: &PreparedClip,
        step: usize,
        record: &mut StepRecord,
        inspect: impl FnOnce(&mut [Tensor]),
    ) -> Result<(), TrainerError> {
        let mut tape = Tape::new();
        let out: pipeline::StepOutput =
            forward(&self.net, &self.config, clip, step, true, &mut tape)?;
        record.seconds = StepSeconds::from_stages(&out.times);
        record.anchors = out.anchors;
        record.left_out = out.skips;
        record.anchor_cycle_error = finite(out.anchor_cycle_error);
        record.cycle = finite(out.cycle_loss);
        record.registration = finite(out.registration_loss);
        let loss = out.loss.double_value(&[]);
        record.loss = finite(loss);
        if !loss.is_finite() {
            return Err(TrainerError::NonFinite {
                what: format!("loss ({loss})"),
            });
        }
        let clock = Instant::now();
        let tensors: Vec<Tensor> = self.params.iter().map(|(_, t)| t.shallow_clone()).collect();
        let mut grads = tape.backward(&out.loss, &tensors)?;
        record.seconds.backward = clock.elapsed().as_secs_f64();
        inspect(&mut grads);
        let norm = tch::no_grad(|| {
            grads
                .iter()
                .map(|g| {
                    g.to_kind(Kind::Double)
                        .square()
                        .sum(Kind::Double)
                        .double_value(&[])
                })
                .sum::<f64>()
                .sqrt()
        });
        if !norm.is_finite() {
            let name = self
                .params
                .iter()
                .zip(&grads)
                .find(|(_, g)| g.isfinite().all().int64_value(&[]) == 0)
                .map_or_else(|| "?".to_string(), |((n, _), _)| n.clone());
            return Err(TrainerError::NonFinite {
                what: format!("gradient (first non-finite: {name})"),
            });
        }
        record.grad_norm = Some(norm);
        let clip_at = self.config.optim.grad_clip;
        if clip_at > 0.0 && norm > clip_at {
            let scale = clip_at / norm;
            grads = tch::no_grad(|| grads.iter().map(|g| g * scale).collect());
            record.clipped = true;
        }
        self.optimizer
            .set_learning_rate(self.config.optim.learning_rate_at(step));
        self.optimizer.step(&self.params, &grads)?;
        if let Some(name) = first_non_finite(&self.params) {
            // Adam's update is bounded by the learning rate; only an absurd rate gets here.
            return Err(TrainerError::Config {
                reason: format!(
                    "parameter {name} is not finite after the update of step {step}; \
                     its learning rate {} is too large",
                    self.optimizer.learning_rate()
                ),
            });
        }
        Ok(())
    }
}

/// The first dotted key where two TOML values differ.
fn first_differing_key(
    prefix: &str,
    a: Option<&toml::Value>,
    b: Option<&toml::Value>,
) -> Option<String> {
    match (a, b) {
        (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| {
                let path = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                first_differing_key(&path, x.get(k), y.get(k))
            })
        }
        (x, y) if x == y => None,
        _ => Some(prefix.to_string()),
    }
}
