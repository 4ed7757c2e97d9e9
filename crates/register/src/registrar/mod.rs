//! The test-time registration path (paper, Test Time) and the library's entry point,
//! [`Registrar`], one module per stage: [`coarse`] matching, [`fine`] matching, the
//! [`pose`] (and the optional inner iterations), and the [`sequence`] of frames.
//!
//! No anchors are learned or stored at test time. For two frames `i` (source) and `j`
//! (target):
//!
//! 1. coarse matching: Sinkhorn with slack on the 1/4-resolution descriptors, and mutual
//!    best matches of the plan above a threshold, with valid depth in both cells; these
//!    matches play the role of the anchors;
//! 2. the fine maps `Z_i` at 1/2 resolution, with the anchor distance embedding measured
//!    against the 3D points of those matches (the strongest `max_embedding_anchors`);
//! 3. for each match `(r, s)`: its fine position `r^` (the top-left fine pixel of coarse
//!    cell `r`) and `s^`; the `w x w` window of `Z_j` around `s^`; the centre feature
//!    `Z_i(r^)` correlated with every window feature, softmax, expectation: the refined
//!    correspondence (soft-argmax);
//! 4. confidence of a correspondence: plan mass of the coarse match times the heat map's
//!    sharpness; hard matches keep those above `min_confidence`;
//! 5. the pose by weighted Kabsch only (no RANSAC), by default re-solved three times with
//!    Cauchy weights of the residuals (`robust_iterations`, beyond the paper; 0 gives the
//!    paper's single Kabsch);
//! 6. optionally, beyond the paper (`RegistrarConfig::inner_iterations > 0`): the
//!    training-time inner iterations from that pose, with the strongest coarse matches as
//!    the anchors (window Sinkhorn with the spatial-coherence and geometric costs, weighted
//!    Kabsch, GRU update; [`crate::pipeline::inner`]);
//! 7. optionally, beyond the paper (`RegistrarConfig::refine`): dense point-to-plane ICP
//!    on both depth maps from that pose, kept where it raises the clouds' overlap
//!    ([`crate::refine`]).
//!
//! The pose confidence is the inlier mass of the final Kabsch, `sum_k c_k [e_k < tau] /
//! sum_k c_k` with residuals `e_k = |T x_k - y_k|` and `tau = inlier_threshold_m`, times
//! `min(1, n_inliers / 30)` so a pose carried by a handful of points is not trusted.
//!
//! A sequence computes each frame's backbone features and coarse descriptors once
//! ([`Registrar::frame_features`], [`Registrar::register_features`]) for the pairs it is
//! part of.
//!
//! Relative poses follow the workspace convention: `T_ij` maps camera-`i` points into
//! camera `j`.

mod coarse;
mod fine;
mod pose;
mod sequence;

pub use coarse::COARSE_TOLERANCE;
pub use pose::{INNER_GEOMETRIC_SCALE_PX, INNER_SINKHORN_ITERATIONS};
pub use sequence::{SequenceEdge, SequenceResult, pair_count, register_frames};

use std::path::Path;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Instant;

use anchorreg_geometry::Se3;
use anchorreg_network::FeatureNetwork;
use anchorreg_rgbd::RgbdFrame;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::RegisterError;
use crate::pipeline::clip::PreparedClip;
use crate::pipeline::inner::PoseUpdateForm;
use crate::refine::{DenseRefinement, RefinementReport, pixel_matches, refine_pose};
use coarse::{CoarseScratch, coarse_matches};
use pose::PoseEstimate;

/// The shortest image side (pixels) a frame must have to be registered: the network's
/// smallest input (`RegistrarConfig::image_size` 32, an 8x8 coarse grid). A smaller frame
/// could only be enlarged into the input, inventing the detail its features would rest
/// on; [`Registrar::register`] refuses it with [`RegisterError::Data`].
pub const MIN_IMAGE_SIDE: u32 = 32;

/// Settings of the test-time path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegistrarConfig {
    /// Square network input size (centre crop, resize).
    pub image_size: u32,
    /// Depth beyond this range (metres) is ignored.
    pub max_depth: f32,
    /// Iterations of the coarse Sinkhorn.
    pub coarse_iterations: usize,
    /// Minimum coarse plan mass of a mutual match.
    pub match_threshold: f64,
    /// At most this many coarse matches are refined (the strongest).
    pub max_matches: usize,
    /// At most this many matches serve as anchors of the distance embedding.
    pub max_embedding_anchors: usize,
    /// Side of the refinement window at 1/2 resolution (odd).
    pub window: usize,
    /// Correspondences below this confidence are dropped (hard matches).
    pub min_confidence: f64,
    /// Residual (metres) under which a correspondence counts as an inlier of the pose.
    pub inlier_threshold_m: f64,
    /// Beyond the paper: this many training-time inner iterations (windows around the
    /// coarse matches, spatial-coherence and geometric costs, window Sinkhorn, weighted
    /// Kabsch, GRU update) after the paper's pose; 0 (the default) is the paper's path.
    #[serde(default)]
    pub inner_iterations: usize,
    /// Beyond the paper: re-solves of the weighted Kabsch with each correspondence's
    /// confidence scaled by the Cauchy weight of its residual under the previous pose,
    /// `c_k / (1 + (e_k / tau)^2)` with `tau = inlier_threshold_m`; 0 is the paper's
    /// single weighted Kabsch.
    #[serde(default)]
    pub robust_iterations: usize,
    /// Where the optional inner iterations apply the GRU's update: the form the network
    /// was trained with (the default model: `kabsch_retraction`; see
    /// [`PoseUpdateForm`]).
    #[serde(default = "default_pose_update")]
    pub pose_update: PoseUpdateForm,
    /// Beyond the paper: dense point-to-plane refinement of the final pose on both depth
    /// maps, kept only where it raises their overlap ([`crate::refine`]). `None` (the
    /// default) is the paper's path.
    #[serde(default)]
    pub refine: Option<DenseRefinement>,
    /// Beyond the paper: the coarse plan only over candidate pairs, the cells of each 2 x 2
    /// block's this many best blocks in the other frame by mean descriptor (both frames
    /// propose; [`anchorreg_matching::candidates`]), with a sparse Sinkhorn. `None` (the
    /// default) is the paper's all-pairs plan.
    #[serde(default)]
    pub coarse_candidate_blocks: Option<usize>,
}

/// The default model's pose-update form.
fn default_pose_update() -> PoseUpdateForm {
    PoseUpdateForm::KabschRetraction
}

impl Default for RegistrarConfig {
    fn default() -> Self {
        Self {
            // The paper's input size: with the default model 128 leaves about half the
            // held-out rendered pairs within 5 degrees and 5 cm, 256 about 85 %. From 1 to
            // 10 coarse iterations give the same accuracy at 256 (the plan's mutual maxima
            // settle first); 3 keep a margin and cost a third of 10 (docs/results.md).
            image_size: 256,
            max_depth: 6.0,
            coarse_iterations: 3,
            match_threshold: 0.0,
            max_matches: 400,
            max_embedding_anchors: 64,
            window: 5,
            min_confidence: 0.0,
            inlier_threshold_m: 0.05,
            inner_iterations: 0,
            // Three Cauchy re-weightings of the Kabsch: on the rendered tuning set 41/50
            // pairs within 5 cm become 50/50, on SUN3D 15/30 become 29/30; more change
            // nothing (docs/results.md, "Robust re-weighting of the Kabsch").
            robust_iterations: 3,
            pose_update: default_pose_update(),
            refine: None,
            coarse_candidate_blocks: None,
        }
    }
}

/// One correspondence between the source and the target frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Correspondence {
    /// Pixel in the source frame's original image.
    pub source_pixel: [f64; 2],
    /// Pixel in the target frame's original image (sub-pixel, from the soft-argmax).
    pub target_pixel: [f64; 2],
    /// 3D point in the source camera (metres).
    pub source_point: [f64; 3],
    /// 3D point in the target camera (metres).
    pub target_point: [f64; 3],
    /// Confidence in `[0, 1]`.
    pub confidence: f64,
}

/// Seconds per stage of one registration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RegistrationTimes {
    /// Preprocessing and point grids.
    pub prepare: f64,
    /// Backbone and descriptors.
    pub features: f64,
    /// Coarse Sinkhorn and mutual matches.
    pub coarse: f64,
    /// Attention over the fine maps and soft-argmax in the windows.
    pub fine: f64,
    /// The optional inner iterations (`RegistrarConfig::inner_iterations`).
    pub inner: f64,
    /// Weighted Kabsch and confidence.
    pub pose: f64,
    /// The optional dense refinement (`RegistrarConfig::refine`).
    pub refine: f64,
}

/// How a registration reached its pose.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum RegistrationStatus {
    /// Every stage ran as designed.
    Ok,
    /// A pose was estimated, but a refinement stage fell back (a robust re-weighting or an
    /// inner iteration found no pose and the previous one was kept): usable, with care.
    Degenerate {
        /// What fell back.
        reason: String,
    },
    /// No pose could be estimated (too few or degenerate correspondences): `t_ij` is the
    /// identity with confidence 0 and must not be used.
    Failed {
        /// Why.
        reason: String,
    },
}

impl RegistrationStatus {
    /// Whether no pose was estimated.
    pub fn is_failed(&self) -> bool {
        matches!(self, Self::Failed { .. })
    }

    /// The reason of a degenerate or failed registration.
    pub fn reason(&self) -> Option<&str> {
        match self {
            Self::Ok => None,
            Self::Degenerate { reason } | Self::Failed { reason } => Some(reason),
        }
    }
}

/// The result of registering a source frame `i` to a target frame `j`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Registration {
    /// How the pose was reached; [`RegistrationStatus::Failed`] means `t_ij` is not an
    /// estimate.
    pub status: RegistrationStatus,
    /// `T_ij`, mapping source-camera points into the target camera.
    pub t_ij: Se3,
    /// The correspondences the pose rests on, most confident first.
    pub correspondences: Vec<Correspondence>,
    /// Pose confidence in `[0, 1]` (module docs).
    pub confidence: f64,
    /// Fraction of the correspondence mass within the inlier threshold.
    pub inlier_fraction: f64,
    /// Time per stage.
    pub times: RegistrationTimes,
    /// What the optional dense refinement did (`None`, and left out of the JSON, when it
    /// was not asked for or the registration failed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refinement: Option<RefinementReport>,
}

/// One frame prepared for the network with its backbone features and coarse descriptors
/// ([`Registrar::frame_features`]), reusable for every pair the frame is part of.
pub struct FrameFeatures {
    /// The frame itself (the fine stage maps pixels back to it; the refinement reads its
    /// depth).
    pub frame: RgbdFrame,
    prepared: PreparedClip,
    features: Tensor,
    descriptors: Tensor,
    /// Seconds spent preparing the frame and computing its features.
    pub seconds: [f64; 2],
}

fn check_frame_size(frame: &RgbdFrame) -> Result<(), RegisterError> {
    let (w, h) = (frame.camera.width, frame.camera.height);
    if w.min(h) < MIN_IMAGE_SIDE {
        return Err(RegisterError::Data {
            reason: format!(
                "frame {} is {w}x{h} pixels; the network needs images of at least \
                 {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE}",
                frame.name
            ),
        });
    }
    Ok(())
}

fn check_depth(
    grid: &crate::pipeline::clip::PointGrid,
    frame: &RgbdFrame,
    max_depth: f32,
) -> Result<(), RegisterError> {
    if grid.valid_fraction() == 0.0 {
        return Err(RegisterError::Data {
            reason: format!(
                "frame {} has no valid depth within max_depth {max_depth} m in its centre crop",
                frame.name
            ),
        });
    }
    Ok(())
}

/// Registers RGB-D frames with a trained network: the library's entry point.
///
/// Threads: the path interleaves libtorch's OpenMP threads with host kernels on rayon's.
/// Run it with `OMP_WAIT_POLICY=PASSIVE` (what `cargo xtask register`, `eval` and `demo`
/// set): under OpenMP's default active waiting, libtorch's idle threads spin on after each
/// of its calls and take the cores from the host kernels that follow (the fine descriptors
/// of a pair at 128 x 128 took 15-16 ms instead of 9-10 ms; docs/benchmarks.md).
///
/// ```
/// use anchorreg_network::{FeatureNetwork, NetworkConfig};
/// use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
/// use anchorreg::{Registrar, RegistrarConfig};
/// # let settings = RenderSettings::square(128)?;
/// # let scene = SyntheticSequence::generate(1, 12, &settings, &SequenceConfig::for_image(128, 128), None)?;
/// # let (source, target) = (scene.frame(0)?, scene.frame(10)?);
/// // An untrained network here; `Registrar::from_checkpoint` loads trained weights.
/// let net = FeatureNetwork::with_seed(&NetworkConfig::default(), tch::Device::Cpu, 0)?;
/// let registrar = Registrar::new(net, RegistrarConfig::default());
/// let result = registrar.register(&source, &target)?;
/// let t_ij = result.t_ij; // maps source-camera points into the target camera
/// assert!((0.0..=1.0).contains(&result.confidence));
/// assert!(t_ij.translation.norm().is_finite());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct Registrar {
    config: RegistrarConfig,
    /// libtorch tensors may move between threads but not be shared, so registrations from
    /// several threads take turns on the network and the coarse buffers.
    worker: Mutex<Worker>,
}

/// What one registration uses exclusively.
struct Worker {
    net: FeatureNetwork,
    scratch: CoarseScratch,
}

/// The network of a [`Registrar`], borrowed ([`Registrar::network`]); registrations wait
/// while it is held.
pub struct NetworkGuard<'a>(MutexGuard<'a, Worker>);

impl std::ops::Deref for NetworkGuard<'_> {
    type Target = FeatureNetwork;

    fn deref(&self) -> &FeatureNetwork {
        &self.0.net
    }
}

// A registrar is shared between threads (a server, a parallel evaluation); keep it so.
const _: () = {
    const fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Registrar>();
};

impl Registrar {
    /// A registrar over a network.
    pub fn new(net: FeatureNetwork, config: RegistrarConfig) -> Self {
        Self {
            config,
            worker: Mutex::new(Worker {
                net,
                scratch: CoarseScratch::default(),
            }),
        }
    }

    /// Loads the network from a checkpoint written by the trainer.
    pub fn from_checkpoint(
        path: impl AsRef<Path>,
        config: RegistrarConfig,
    ) -> Result<Self, RegisterError> {
        Self::from_checkpoint_on(path, config, anchorreg_network::default_device())
    }

    /// As [`Self::from_checkpoint`], with the network on `device`.
    pub fn from_checkpoint_on(
        path: impl AsRef<Path>,
        config: RegistrarConfig,
        device: tch::Device,
    ) -> Result<Self, RegisterError> {
        let net = FeatureNetwork::load(path.as_ref(), device)?;
        Ok(Self::new(net, config))
    }

    /// The network (registrations from other threads wait while it is borrowed).
    pub fn network(&self) -> NetworkGuard<'_> {
        NetworkGuard(self.lock())
    }

    /// The network, giving the registrar up.
    pub fn into_network(self) -> FeatureNetwork {
        self.worker
            .into_inner()
            .unwrap_or_else(PoisonError::into_inner)
            .net
    }

    /// The worker; a registration that panicked mid-way leaves only stale buffer contents,
    /// which every use overwrites, so a poisoned lock is taken as it is.
    fn lock(&self) -> MutexGuard<'_, Worker> {
        self.worker.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The settings.
    pub fn config(&self) -> &RegistrarConfig {
        &self.config
    }

    /// Replaces the settings (the network stays).
    pub fn set_config(&mut self, config: RegistrarConfig) {
        self.config = config;
    }

    /// Registers `source` (frame `i`) to `target` (frame `j`).
    pub fn register(
        &self,
        source: &RgbdFrame,
        target: &RgbdFrame,
    ) -> Result<Registration, RegisterError> {
        tch::no_grad(|| self.register_inner(source, target))
    }

    fn register_inner(
        &self,
        source: &RgbdFrame,
        target: &RgbdFrame,
    ) -> Result<Registration, RegisterError> {
        let cfg = &self.config;
        let mut worker = self.lock();
        let mut times = RegistrationTimes::default();
        let clock = Instant::now();
        let frames = [source, target];
        for frame in frames {
            check_frame_size(frame)?;
        }
        let device = worker.net.device();
        let prepared = PreparedClip::from_frames(&frames, cfg.image_size, cfg.max_depth, device)?;
        for (grid, frame) in prepared.quarter.iter().zip(frames) {
            check_depth(grid, frame, cfg.max_depth)?;
        }
        times.prepare = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let backbone = worker.net.extract(&prepared.images, false)?;
        let descriptors = worker.net.coarse_descriptors(&backbone.features)?;
        times.features = clock.elapsed().as_secs_f64();
        self.match_and_pose(
            &mut worker,
            &prepared,
            &backbone.features,
            &descriptors,
            [source, target],
            times,
        )
    }

    /// Prepares `frame` and computes its backbone features and coarse descriptors once,
    /// for every pair it takes part in ([`Self::register_features`]); a sequence computes
    /// each frame's features once instead of once per pair.
    pub fn frame_features(&self, frame: RgbdFrame) -> Result<FrameFeatures, RegisterError> {
        tch::no_grad(|| {
            let cfg = &self.config;
            let worker = self.lock();
            let clock = Instant::now();
            check_frame_size(&frame)?;
            let prepared =
                PreparedClip::single(&frame, cfg.image_size, cfg.max_depth, worker.net.device())?;
            check_depth(&prepared.quarter[0], &frame, cfg.max_depth)?;
            let prepare = clock.elapsed().as_secs_f64();
            let clock = Instant::now();
            let backbone = worker.net.extract(&prepared.images, false)?;
            let descriptors = worker.net.coarse_descriptors(&backbone.features)?;
            Ok(FrameFeatures {
                frame,
                prepared,
                features: backbone.features,
                descriptors,
                seconds: [prepare, clock.elapsed().as_secs_f64()],
            })
        })
    }

    /// Registers `source` to `target` from their [`FrameFeatures`]: the same stages as
    /// [`Self::register`] after the features. The backbone runs per frame here, in pairs
    /// there, which may move the result by float rounding. `times.prepare` and
    /// `times.features` are zero: the features' own `seconds` hold them.
    pub fn register_features(
        &self,
        source: &FrameFeatures,
        target: &FrameFeatures,
    ) -> Result<Registration, RegisterError> {
        tch::no_grad(|| {
            let mut worker = self.lock();
            let prepared = PreparedClip::join(&[&source.prepared, &target.prepared]);
            let features = Tensor::cat(&[&source.features, &target.features], 0);
            let descriptors = Tensor::cat(&[&source.descriptors, &target.descriptors], 0);
            self.match_and_pose(
                &mut worker,
                &prepared,
                &features,
                &descriptors,
                [&source.frame, &target.frame],
                RegistrationTimes::default(),
            )
        })
    }

    /// The stages after the features: coarse matches, fine matching, pose, the optional
    /// inner iterations and refinement.
    fn match_and_pose(
        &self,
        worker: &mut Worker,
        prepared: &PreparedClip,
        features: &Tensor,
        descriptors: &Tensor,
        [source, target]: [&RgbdFrame; 2],
        mut times: RegistrationTimes,
    ) -> Result<Registration, RegisterError> {
        let cfg = &self.config;
        let Worker { net, scratch } = worker;
        let clock = Instant::now();
        let scalars = net.scalars();
        let temperature = scalars.temperature().double_value(&[]);
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let matches = coarse_matches(
            scratch,
            descriptors,
            temperature,
            scalars.coarse_dustbin().double_value(&[]),
            qi,
            qj,
            cfg,
        )?;
        times.coarse = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        // The paper's path reads only the centre pixels of frame i and the windows of
        // frame j; the optional inner iterations read whole window maps.
        let correspondences = if matches.is_empty() {
            Vec::new()
        } else {
            let windows = self.select_windows(prepared, &matches);
            self.refine_matches(
                net,
                prepared,
                features,
                &matches,
                &windows,
                temperature,
                source,
                target,
            )?
        };
        let fine = if cfg.inner_iterations > 0 && !matches.is_empty() {
            Some(self.fine_descriptors(net, prepared, features, &matches)?)
        } else {
            None
        };
        times.fine = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let kept: Vec<Correspondence> = correspondences
            .into_iter()
            .filter(|c| c.confidence >= cfg.min_confidence)
            .collect();
        let PoseEstimate {
            mut pose,
            confidence,
            inlier_fraction,
            mut status,
        } = self.pose(&kept);
        times.pose = clock.elapsed().as_secs_f64();

        if let (true, Some(fine), false) = (cfg.inner_iterations > 0, &fine, status.is_failed()) {
            let clock = Instant::now();
            let (refined, stopped) = self.inner_iterations(net, prepared, fine, &matches, pose)?;
            pose = refined;
            if let (Some(reason), RegistrationStatus::Ok) = (stopped, &status) {
                status = RegistrationStatus::Degenerate { reason };
            }
            times.inner = clock.elapsed().as_secs_f64();
        }
        let refinement = match (&cfg.refine, status.is_failed()) {
            (Some(settings), false) => {
                let matches = pixel_matches(&kept);
                let (refined, report) = refine_pose(source, target, &pose, &matches, settings);
                pose = refined;
                times.refine = report.seconds;
                Some(report)
            }
            _ => None,
        };
        Ok(Registration {
            status,
            t_ij: pose,
            correspondences: kept,
            confidence,
            inlier_fraction,
            times,
            refinement,
        })
    }
}
