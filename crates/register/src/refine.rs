//! Dense refinement of a pose on both depth maps, beyond the paper: robust point-to-plane
//! ICP, coarse to fine ([`anchorreg_geometry::icp`]), seeded by any pose (the learned one
//! in [`crate::Registrar`] with `RegistrarConfig::refine`, or a peer's), and kept only when
//! it raises the overlap of the two clouds.
//!
//! Overlap: the fraction of the source's sampled depth pixels whose projective partner in
//! the target lies within `overlap_distance_m` ([`anchorreg_geometry::icp::overlap`]). The
//! refined pose replaces the seed only when its overlap is higher; the report says whether
//! it did, and why not.

use anchorreg_geometry::Se3;
use anchorreg_geometry::icp::{IcpLevel, IcpOptions, OrganizedCloud, cloud_overlap, refine_clouds};
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::preprocess::limit_depth;
use serde::{Deserialize, Serialize};

/// The refinement's settings, in pixels of a 640-pixel-wide image (scaled to the frame's
/// width): three levels, each half the stride and half the distance gate of the previous.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenseRefinement {
    /// Stride of the finest level at 640 pixels wide (the levels use 4x, 2x, 1x).
    pub finest_stride: usize,
    /// Distance gate of the coarsest level (metres; halved at each finer level).
    pub coarse_distance_m: f64,
    /// Gauss-Newton steps per level.
    pub iterations: usize,
    /// Pairs whose normals differ by more than this (degrees) are dropped.
    pub max_normal_angle_deg: f64,
    /// A source pixel overlaps when its partner lies within this (metres).
    pub overlap_distance_m: f64,
    /// Depth beyond this (metres) is left out.
    pub max_depth: f32,
}

impl Default for DenseRefinement {
    /// Strides 8, 4, 2 and gates 10, 5, 2.5 cm at VGA, 10 steps a level, normals within
    /// 30 degrees, overlap within 2 cm, depth up to 6 m.
    fn default() -> Self {
        Self {
            finest_stride: 2,
            coarse_distance_m: 0.10,
            iterations: 10,
            max_normal_angle_deg: 30.0,
            overlap_distance_m: 0.02,
            max_depth: 6.0,
        }
    }
}

impl DenseRefinement {
    /// The ICP schedule for an image `width` pixels wide.
    pub fn icp_options(&self, width: u32) -> IcpOptions {
        let scale = f64::from(width) / 640.0;
        let finest = ((self.finest_stride as f64 * scale).round() as usize).max(1);
        IcpOptions {
            levels: [4, 2, 1]
                .iter()
                .enumerate()
                .map(|(k, factor)| IcpLevel {
                    stride: finest * factor,
                    max_distance_m: self.coarse_distance_m / f64::from(1u32 << k),
                    iterations: self.iterations,
                })
                .collect(),
            max_normal_angle_deg: self.max_normal_angle_deg,
            min_pairs: 100,
        }
    }
}

/// What the refinement did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefinementReport {
    /// Whether the refined pose replaced the seed.
    pub applied: bool,
    /// Overlap under the seed.
    pub overlap_before: f64,
    /// Overlap under the refined pose (the seed's when ICP failed).
    pub overlap_after: f64,
    /// ICP's last point-to-plane RMS residual (metres), when it ran.
    pub rmse_m: Option<f64>,
    /// Why the seed was kept, when it was.
    pub reason: Option<String>,
    /// Seconds the refinement took.
    pub seconds: f64,
}

/// The frame's depth as a cloud, depth beyond `max_depth` (and non-finite) left out.
fn cloud(frame: &RgbdFrame, max_depth: f32) -> Result<OrganizedCloud, String> {
    let mut depth = frame.depth.clone();
    limit_depth(&mut depth, f32::MIN_POSITIVE, max_depth);
    OrganizedCloud::from_depth(&frame.camera, &depth).map_err(|e| format!("{}: {e}", frame.name))
}

/// Refines `seed` (`T_ij`, source into target) on the frames' depth maps; returns the pose
/// to use (the refined one only when it overlaps more) and the report. Never fails: a
/// refinement that cannot run keeps the seed and says why.
pub fn refine_pose(
    source: &RgbdFrame,
    target: &RgbdFrame,
    seed: &Se3,
    settings: &DenseRefinement,
) -> (Se3, RefinementReport) {
    let clock = std::time::Instant::now();
    let options = settings.icp_options(source.camera.width);
    let stride = options.levels.last().map_or(1, |l| l.stride);
    let keep = |before: f64, reason: String| {
        (
            *seed,
            RefinementReport {
                applied: false,
                overlap_before: before,
                overlap_after: before,
                rmse_m: None,
                reason: Some(reason),
                seconds: clock.elapsed().as_secs_f64(),
            },
        )
    };
    let (cs, ct) = match (
        cloud(source, settings.max_depth),
        cloud(target, settings.max_depth),
    ) {
        (Ok(cs), Ok(ct)) => (cs, ct),
        (Err(e), _) | (_, Err(e)) => return keep(0.0, format!("depth of {e}")),
    };
    let measure = |pose: &Se3| cloud_overlap(&cs, &ct, pose, stride, settings.overlap_distance_m);
    let before = measure(seed);
    let fit = match refine_clouds(&cs, &ct, seed, &options) {
        Ok(fit) => fit,
        Err(e) => return keep(before, format!("ICP: {e}")),
    };
    let after = measure(&fit.pose);
    let applied = after > before;
    (
        if applied { fit.pose } else { *seed },
        RefinementReport {
            applied,
            overlap_before: before,
            overlap_after: after,
            rmse_m: Some(fit.rmse_m),
            reason: (!applied)
                .then(|| format!("the refined pose overlaps {after:.3}, the seed {before:.3}")),
            seconds: clock.elapsed().as_secs_f64(),
        },
    )
}
