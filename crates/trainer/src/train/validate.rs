//! Validation on held-out clips: the relative poses of [`forward`] in evaluation mode
//! (`train = false`, no gradient) against the ground truth, beside the identity pose as a
//! do-nothing reference.

use anchorreg_geometry::Se3;
use anchorreg_geometry::metrics::{PoseError, pose_error, summarize};
use anchorreg_network::FeatureNetwork;
use serde::{Deserialize, Serialize};

use crate::TrainerError;
use crate::baselines::forward;
use crate::config::TrainConfig;
use anchorreg::bridge::Tape;
use anchorreg::pipeline::clip::PreparedClip;

/// Median and mean rotation (degrees) and translation (centimetres) errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Median rotation error, degrees.
    pub rotation_median_deg: f64,
    /// Mean rotation error, degrees.
    pub rotation_mean_deg: f64,
    /// Median translation error, centimetres.
    pub translation_median_cm: f64,
    /// Mean translation error, centimetres.
    pub translation_mean_cm: f64,
}

impl ErrorStats {
    /// The statistics of `errors`; `None` when empty.
    pub fn of(errors: &[PoseError]) -> Option<Self> {
        let r: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
        let t: Vec<f64> = errors.iter().map(|e| e.translation_cm).collect();
        let (r, t) = (summarize(&r, &[]).ok()?, summarize(&t, &[]).ok()?);
        Some(Self {
            rotation_median_deg: r.median,
            rotation_mean_deg: r.mean,
            translation_median_cm: t.median,
            translation_mean_cm: t.mean,
        })
    }
}

/// One validation's line of `validation.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationRecord {
    /// The training step after which it ran (steps `0..step` done).
    pub step: usize,
    /// Clips evaluated.
    pub clips: usize,
    /// Pairs with an estimate.
    pub pairs: usize,
    /// Clips whose forward pass failed (counted, not fatal).
    pub failed_clips: usize,
    /// The method's errors.
    pub estimate: Option<ErrorStats>,
    /// The identity pose's errors on the same pairs.
    pub identity: Option<ErrorStats>,
    /// Mean total loss over the clips.
    pub mean_loss: Option<f64>,
    /// Seconds the validation took.
    pub seconds: f64,
}

/// Evaluates `net` on `clips` after `step` training steps. The pipeline runs past the
/// anchor warm-up with a fixed seed, so validations of different steps are comparable.
pub fn validate(
    net: &FeatureNetwork,
    config: &TrainConfig,
    clips: &[PreparedClip],
    step: usize,
) -> Result<ValidationRecord, TrainerError> {
    let clock = std::time::Instant::now();
    let mut estimate = Vec::new();
    let mut identity = Vec::new();
    let mut losses = Vec::new();
    let mut failed = 0;
    let eval_step = config.pipeline.anchor_warmup_steps;
    for clip in clips {
        let Some(gt) = &clip.gt_poses else {
            return Err(TrainerError::Data {
                reason: "a validation clip has frames without ground-truth poses".into(),
            });
        };
        tch::manual_seed(config.optim.seed as i64);
        let out = tch::no_grad(|| {
            let mut tape = Tape::new();
            forward(net, config, clip, eval_step, false, &mut tape)
        });
        let Ok(out) = out else {
            failed += 1;
            continue;
        };
        losses.push(out.loss.double_value(&[]));
        for (i, j, t_ij) in &out.relative {
            let truth = Se3::relative(&gt[*i], &gt[*j]);
            if let (Ok(e), Ok(id)) = (
                pose_error(t_ij, &truth),
                pose_error(&Se3::identity(), &truth),
            ) {
                estimate.push(e);
                identity.push(id);
            }
        }
    }
    let finite_losses: Vec<f64> = losses.iter().copied().filter(|v| v.is_finite()).collect();
    Ok(ValidationRecord {
        step,
        clips: clips.len(),
        pairs: estimate.len(),
        failed_clips: failed,
        estimate: ErrorStats::of(&estimate),
        identity: ErrorStats::of(&identity),
        mean_loss: (!finite_losses.is_empty())
            .then(|| finite_losses.iter().sum::<f64>() / finite_losses.len() as f64),
        seconds: clock.elapsed().as_secs_f64(),
    })
}
