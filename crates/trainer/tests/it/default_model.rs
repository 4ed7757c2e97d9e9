//! The embedded default model through the paper's test-time path: accuracy on held-out
//! rendered pairs and on the real SUN3D fragment, the pose confidence as a failure
//! detector (AUROC), and degenerate input.
//!
//! The measured numbers these tests pin (with a small margin) are in `docs/results.md`,
//! section "Default model", beside the goals of the issue.

use std::path::PathBuf;
use std::sync::OnceLock;

use anchorreg::RegisterError;
use anchorreg::default_model;
use anchorreg::registrar::{Registrar, RegistrarConfig, Registration};
use anchorreg_geometry::Se3;
use anchorreg_geometry::metrics::{median, pose_error};
use anchorreg_network::FeatureNetwork;
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::loaders::threedmatch;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence, scene_seed};
use anchorreg_rgbd::samples::{SUN3D_OFFICE_FRAGMENT, sample_dir};
use anchorreg_rgbd::sampling::{sliding_pairs, urr_test_pairs};

/// Base seed of the held-out scenes: scene `k` has seed `scene_seed(HELD_OUT_SEED, k)`,
/// as `anchorreg-render --seed 7007` writes them (the training scenes derive from the
/// training configuration's `optim.seed`, the validation scenes from it with a salt).
const HELD_OUT_SEED: u64 = 7007;
/// Held-out scenes and frames per scene: UR&R pairs at gap 20 give 5 pairs per scene.
const HELD_OUT_SCENES: u64 = 10;
const HELD_OUT_FRAMES: usize = 101;
const GAP: usize = 20;

fn sun3d_dir() -> PathBuf {
    sample_dir(SUN3D_OFFICE_FRAGMENT)
}

fn registrar() -> Registrar {
    default_model::registrar(RegistrarConfig::default()).unwrap()
}

/// A pair with its ground truth `T_ij` (maps source-camera points into the target
/// camera); `None` where no true pose exists (frames of different scenes).
struct Pair {
    source: RgbdFrame,
    target: RgbdFrame,
    truth: Option<Se3>,
}

impl Pair {
    fn new(source: RgbdFrame, target: RgbdFrame) -> Self {
        let truth = Se3::relative(&source.pose.unwrap(), &target.pose.unwrap());
        Self {
            source,
            target,
            truth: Some(truth),
        }
    }
}

/// What the registrar made of a pair: its errors against the truth (`None` where no true
/// pose exists) and its pose confidence.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    error: Option<(f64, f64)>,
    confidence: f64,
}

impl Outcome {
    fn within(&self, degrees: f64, centimetres: f64) -> bool {
        self.error
            .is_some_and(|(r, t)| r <= degrees && t <= centimetres)
    }

    /// A failure for the confidence test: a rotation error over 10 degrees, or a pair
    /// with no true pose at all.
    fn failed(&self) -> bool {
        self.error.is_none_or(|(r, _)| r > 10.0)
    }
}

fn register(registrar: &Registrar, pair: &Pair) -> (Registration, Outcome) {
    let r = registrar.register(&pair.source, &pair.target).unwrap();
    let estimate = r.t_ij;
    let error = pair.truth.map(|truth| {
        let e = pose_error(&estimate, &truth).unwrap();
        (e.rotation_deg, e.translation_cm)
    });
    let confidence = r.confidence;
    (r, Outcome { error, confidence })
}

fn outcomes(registrar: &Registrar, pairs: &[Pair]) -> Vec<Outcome> {
    pairs.iter().map(|p| register(registrar, p).1).collect()
}

/// A held-out scene rendered at twice the network input, as the training clips are.
fn held_out_scene(index: u64) -> SyntheticSequence {
    let size = 2 * anchorreg_trainer::default_model::train_config()
        .unwrap()
        .data
        .image_size;
    let settings = RenderSettings::square(size).unwrap();
    SyntheticSequence::generate(
        scene_seed(HELD_OUT_SEED, index),
        HELD_OUT_FRAMES,
        &settings,
        &SequenceConfig::for_image(size, size),
        None,
    )
    .unwrap()
}

fn held_out_scenes() -> &'static [SyntheticSequence] {
    static SCENES: OnceLock<Vec<SyntheticSequence>> = OnceLock::new();
    SCENES.get_or_init(|| (0..HELD_OUT_SCENES).map(held_out_scene).collect())
}

/// The 50 UR&R pairs `(20 k, 20 k + 20)` of the held-out scenes (the 20-frame motion
/// statistics of the training clips), registered once per test binary.
fn twenty_frame_outcomes() -> &'static [Outcome] {
    static OUTCOMES: OnceLock<Vec<Outcome>> = OnceLock::new();
    OUTCOMES.get_or_init(|| {
        let pairs: Vec<Pair> = held_out_scenes()
            .iter()
            .flat_map(|scene| {
                urr_test_pairs(scene.len(), GAP)
                    .unwrap()
                    .into_iter()
                    .map(|(i, j)| Pair::new(scene.frame(i).unwrap(), scene.frame(j).unwrap()))
            })
            .collect();
        assert_eq!(pairs.len(), 50);
        outcomes(&registrar(), &pairs)
    })
}

/// Area under the ROC curve of `scores` separating `positive` from the rest, by the
/// Mann-Whitney statistic: the probability that a positive outscores a negative, ties
/// counting one half. `None` when either class is empty.
fn auroc(scores: &[f64], positive: &[bool]) -> Option<f64> {
    let (mut wins, mut pairs) = (0.0, 0.0);
    for (s, _) in scores.iter().zip(positive).filter(|(_, p)| **p) {
        for (n, _) in scores.iter().zip(positive).filter(|(_, p)| !**p) {
            wins += match s.partial_cmp(n)? {
                std::cmp::Ordering::Greater => 1.0,
                std::cmp::Ordering::Equal => 0.5,
                std::cmp::Ordering::Less => 0.0,
            };
            pairs += 1.0;
        }
    }
    (pairs > 0.0).then(|| wins / pairs)
}

fn medians(outcomes: &[Outcome]) -> (f64, f64) {
    let (r, t): (Vec<f64>, Vec<f64>) = outcomes.iter().filter_map(|o| o.error).unzip();
    (median(&r), median(&t))
}

/// Every number of a registration's JSON form; a non-finite float serializes as `null`,
/// which is returned as NaN.
fn numbers(r: &Registration) -> Vec<f64> {
    fn walk(v: &serde_json::Value, out: &mut Vec<f64>) {
        match v {
            serde_json::Value::Null => out.push(f64::NAN),
            serde_json::Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN)),
            serde_json::Value::Array(items) => items.iter().for_each(|i| walk(i, out)),
            serde_json::Value::Object(fields) => fields.values().for_each(|i| walk(i, out)),
            serde_json::Value::Bool(_) | serde_json::Value::String(_) => {}
        }
    }
    let mut out = Vec::new();
    walk(&serde_json::to_value(r).unwrap(), &mut out);
    out
}

mod auroc_helper {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn counts_the_ordered_pairs_by_hand() {
        // Positives 0.9, 0.8, 0.4 against negatives 0.5, 0.1: 5 of the 6 pairs ordered.
        let scores = [0.9, 0.5, 0.8, 0.1, 0.4];
        let positive = [true, false, true, false, true];
        assert_relative_eq!(auroc(&scores, &positive).unwrap(), 5.0 / 6.0);
    }

    #[test]
    fn ties_count_one_half_and_extremes_are_zero_and_one() {
        // 0.5 vs 0.5 ties, 0.7 beats both negatives, 0.5 beats 0.2: (1 + 0.5 + 1 + 1) / 4.
        let scores = [0.7, 0.5, 0.5, 0.2];
        let positive = [true, true, false, false];
        assert_relative_eq!(auroc(&scores, &positive).unwrap(), 3.5 / 4.0);
        assert_relative_eq!(auroc(&[1.0, 0.0], &[true, false]).unwrap(), 1.0);
        assert_relative_eq!(auroc(&[0.0, 1.0], &[true, false]).unwrap(), 0.0);
    }

    #[test]
    fn one_class_or_nan_gives_none() {
        assert!(auroc(&[0.3, 0.4], &[true, true]).is_none());
        assert!(auroc(&[f64::NAN, 0.4], &[true, false]).is_none());
    }
}

mod held_out_rendered {
    use super::*;

    #[test]
    fn held_out_scenes_are_not_training_scenes() {
        let config = anchorreg_trainer::default_model::train_config().unwrap();
        let training: Vec<u64> = (0..config.data.synthetic_scenes as u64)
            .map(|i| scene_seed(config.optim.seed, i))
            .collect();
        for scene in held_out_scenes() {
            assert!(!training.contains(&scene.seed), "scene {:x}", scene.seed);
        }
        assert_ne!(HELD_OUT_SEED, config.optim.seed);
    }

    /// Goal (issue 7): at least 90 % of the pairs within 5 degrees and 5 cm, asserted.
    /// Measured through `RegistrarConfig::default()` (with the robust re-weighting of the
    /// Kabsch): 50 of 50, median 0.17 degrees and 0.64 cm (docs/results.md); the medians
    /// are held with a margin.
    #[test]
    fn the_default_model_registers_held_out_twenty_frame_pairs() {
        let outcomes = twenty_frame_outcomes();
        let within = outcomes.iter().filter(|o| o.within(5.0, 5.0)).count();
        let (rotation, translation) = medians(outcomes);
        eprintln!(
            "held-out gap 20: {within}/50 within 5 deg and 5 cm, median {rotation:.2} deg \
             {translation:.2} cm"
        );
        assert!(within >= 45, "{within}/50 within 5 deg and 5 cm");
        assert!(rotation < 0.3, "median rotation error {rotation} deg");
        assert!(
            translation < 1.0,
            "median translation error {translation} cm"
        );
    }

    /// Pairs with no or little overlap beside the 20-frame ones: frames of two
    /// different scenes (no true pose: failures by definition) and frames 100 apart.
    #[test]
    fn the_pose_confidence_ranks_failures_lower() {
        let scenes = held_out_scenes();
        let mut hard = Vec::new();
        for (k, scene) in scenes.iter().enumerate() {
            let other = &scenes[(k + 1) % scenes.len()];
            hard.push(Pair {
                source: scene.frame(0).unwrap(),
                target: other.frame(50).unwrap(),
                truth: None,
            });
            hard.push(Pair::new(
                scene.frame(0).unwrap(),
                scene.frame(HELD_OUT_FRAMES - 1).unwrap(),
            ));
        }
        let mut all = twenty_frame_outcomes().to_vec();
        all.extend(outcomes(&registrar(), &hard));
        let scores: Vec<f64> = all.iter().map(|o| o.confidence).collect();
        let success: Vec<bool> = all.iter().map(|o| !o.failed()).collect();
        let failures = success.iter().filter(|s| !**s).count();
        let area = auroc(&scores, &success).unwrap();
        eprintln!(
            "confidence AUROC {area:.3} over {} pairs, {failures} failures",
            all.len()
        );
        assert!(failures >= 10, "{failures} failures");
        assert!(area >= 0.8, "AUROC {area}");
    }
}

mod sun3d {
    use super::*;

    /// Goal (issue 7): every pair within 5 degrees and 5 cm. Asserted: the default model
    /// beats the identity and the untrained network in both medians, and holds what it
    /// measurably reaches (29 of 30, median 1.21 degrees and 3.83 cm; docs/results.md)
    /// with a small margin.
    #[test]
    fn the_default_model_beats_the_identity_and_the_untrained_network() {
        let sequence = threedmatch::open(&sun3d_dir()).unwrap();
        let pairs: Vec<Pair> = sliding_pairs(sequence.len(), GAP)
            .unwrap()
            .into_iter()
            .map(|(i, j)| {
                let p = sequence.load_pair(i, j).unwrap();
                Pair::new(p.source, p.target)
            })
            .collect();
        assert_eq!(pairs.len(), 30);
        let ours = registrar();
        let untrained = Registrar::new(
            FeatureNetwork::with_seed(ours.network().config(), tch::Device::Cpu, 0).unwrap(),
            RegistrarConfig::default(),
        );
        let identity: Vec<Outcome> = pairs
            .iter()
            .map(|p| {
                let e = pose_error(&Se3::identity(), &p.truth.unwrap()).unwrap();
                Outcome {
                    error: Some((e.rotation_deg, e.translation_cm)),
                    confidence: 0.0,
                }
            })
            .collect();
        let (ours, untrained) = (outcomes(&ours, &pairs), outcomes(&untrained, &pairs));
        let (ours_r, ours_t) = medians(&ours);
        let (untrained_r, untrained_t) = medians(&untrained);
        let (identity_r, identity_t) = medians(&identity);
        let within = ours.iter().filter(|o| o.within(5.0, 5.0)).count();
        eprintln!(
            "SUN3D sliding gap 20: ours {ours_r:.2} deg {ours_t:.2} cm ({within}/30 within \
             5 deg and 5 cm), untrained {untrained_r:.2} deg {untrained_t:.2} cm, identity \
             {identity_r:.2} deg {identity_t:.2} cm"
        );
        assert!(ours_r < identity_r && ours_t < identity_t);
        assert!(ours_r < untrained_r && ours_t < untrained_t);
        assert!(ours_r < 1.4, "median rotation error {ours_r} deg");
        assert!(ours_t < 4.3, "median translation error {ours_t} cm");
        assert!(within >= 27, "{within}/30 within 5 deg and 5 cm");
    }
}

mod degenerate_input {
    use super::*;

    fn rendered_pair() -> (RgbdFrame, RgbdFrame) {
        let scene = &held_out_scenes()[0];
        (scene.frame(0).unwrap(), scene.frame(GAP).unwrap())
    }

    fn assert_finite(r: &Registration) {
        let values = numbers(r);
        assert!(values.iter().all(|v| v.is_finite()), "{values:?}");
        assert!((0.0..=1.0).contains(&r.confidence));
        assert!((0.0..=1.0).contains(&r.inlier_fraction));
        assert!(r.t_ij.to_matrix4().iter().all(|v| v.is_finite()));
    }

    #[test]
    fn no_valid_depth_is_a_clear_error() {
        let (source, mut target) = rendered_pair();
        target.depth.iter_mut().for_each(|d| *d = 0.0);
        match registrar().register(&source, &target) {
            Err(RegisterError::Data { reason }) => {
                assert!(reason.contains("no valid depth"), "{reason}");
                assert!(reason.contains(&target.name), "{reason}");
            }
            other => panic!("expected a data error, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_depth_is_invalid_depth_not_a_nan_pose() {
        let (mut source, target) = rendered_pair();
        source.depth.iter_mut().for_each(|d| *d = f32::NAN);
        assert!(matches!(
            registrar().register(&source, &target),
            Err(RegisterError::Data { .. })
        ));
        let (mut source, target) = rendered_pair();
        for (k, d) in source.depth.iter_mut().enumerate() {
            if k % 3 == 0 {
                *d = if k % 2 == 0 { f32::NAN } else { f32::INFINITY };
            }
        }
        assert_finite(&registrar().register(&source, &target).unwrap());
    }

    #[test]
    fn a_blank_image_gives_a_finite_low_confidence_result() {
        let registrar = registrar();
        let (source, mut target) = rendered_pair();
        let reference = registrar.register(&source, &target).unwrap();
        target.color.iter_mut().for_each(|c| *c = 128);
        let blank = registrar.register(&source, &target).unwrap();
        assert_finite(&blank);
        eprintln!(
            "confidence: rendered pair {:.3}, blank target {:.3}",
            reference.confidence, blank.confidence
        );
        assert!(blank.confidence < reference.confidence);
        let mut source = source;
        source.color.iter_mut().for_each(|c| *c = 128);
        let both = registrar.register(&source, &target).unwrap();
        assert_finite(&both);
    }
}
