//! Dense refinement of a pose on both depth maps, beyond the paper: robust point-to-plane
//! ICP, coarse to fine ([`anchorreg_geometry::icp`]), seeded by any pose (the learned one
//! in [`crate::Registrar`] with `RegistrarConfig::refine`, or a peer's), and kept only when
//! it raises the overlap of the two clouds. Given the seed's pixel matches (the learned
//! correspondences), their reprojection error in the target image joins the depth terms,
//! each scaled by its noise ([`anchorreg_geometry::icp::refine_jointly`]): depth fixes the
//! translation, the matches keep the rotation the colour images see.
//!
//! Overlap: the fraction of the source's sampled depth pixels whose projective partner in
//! the target lies within `overlap_distance_m` ([`anchorreg_geometry::icp::overlap`]). The
//! refined pose replaces the seed only when its overlap is higher; the report says whether
//! it did, and why not.

use anchorreg_geometry::Se3;
use anchorreg_geometry::icp::{
    IcpLevel, IcpOptions, JointOptions, MatchTerm, OrganizedCloud, PixelMatch, cloud_overlap,
    refine_jointly,
};
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::preprocess::limit_depth;
use serde::{Deserialize, Serialize};

use crate::registrar::Correspondence;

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
    /// The matches' term against the depth term's (each averaged over its pairs and
    /// scaled by its noise); `0` is ICP alone, as is a seed without matches.
    #[serde(default = "default_match_weight")]
    pub match_weight: f64,
    /// The matches' error: reprojection (through the source depth) or epipolar (colour
    /// alone).
    #[serde(default)]
    pub match_term: MatchTerm,
}

/// Fewer matches than this leave the refinement to the depth alone.
const MIN_MATCHES: usize = 20;

fn default_match_weight() -> f64 {
    DenseRefinement::default().match_weight
}

impl Default for DenseRefinement {
    /// Strides 8, 4, 2 and gates 10, 5, 2.5 cm at VGA, 10 steps a level, normals within
    /// 30 degrees, overlap within 2 cm, depth up to 6 m, the matches' reprojection term
    /// at a tenth of the depth term's weight (chosen on fr1/rpy training frames, not the
    /// evaluation frames: docs/method.md).
    fn default() -> Self {
        Self {
            finest_stride: 2,
            coarse_distance_m: 0.10,
            iterations: 10,
            max_normal_angle_deg: 30.0,
            overlap_distance_m: 0.02,
            max_depth: 6.0,
            match_weight: 0.1,
            match_term: MatchTerm::Reprojection,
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
    /// Matches whose error entered the last step (0: depth alone).
    #[serde(default)]
    pub matches: usize,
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

/// The correspondences as matches for the joint term: source pixel and point, target
/// pixel, confidence.
pub fn pixel_matches(correspondences: &[Correspondence]) -> Vec<PixelMatch> {
    correspondences
        .iter()
        .map(|c| PixelMatch {
            source_pixel: c.source_pixel.into(),
            source_point: c.source_point.into(),
            target_pixel: c.target_pixel.into(),
            weight: c.confidence,
        })
        .collect()
}

/// Refines `seed` (`T_ij`, source into target) on the frames' depth maps and, with
/// `settings.match_weight > 0`, on `matches` (pixels of the target's original image);
/// returns the pose to use (the refined one only when it overlaps more) and the report.
/// Never fails: a refinement that cannot run keeps the seed and says why.
pub fn refine_pose(
    source: &RgbdFrame,
    target: &RgbdFrame,
    seed: &Se3,
    matches: &[PixelMatch],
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
                matches: 0,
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
    let options = JointOptions {
        icp: options,
        match_weight: settings.match_weight,
        match_term: settings.match_term,
        min_matches: MIN_MATCHES,
    };
    let (fit, used) = match refine_jointly(&cs, &ct, matches, seed, &options) {
        Ok(joint) => (joint.icp, joint.matches),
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
            matches: used,
            reason: (!applied)
                .then(|| format!("the refined pose overlaps {after:.3}, the seed {before:.3}")),
            seconds: clock.elapsed().as_secs_f64(),
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::icp::test_scene_depth;
    use anchorreg_geometry::metrics::pose_error;
    use anchorreg_geometry::{PinholeCamera, Twist};

    fn frame(camera: &PinholeCamera, pose_cw: &Se3, name: &str) -> RgbdFrame {
        RgbdFrame {
            color: vec![0; 3 * (camera.width * camera.height) as usize],
            depth: test_scene_depth(camera, pose_cw),
            camera: *camera,
            pose: None,
            timestamp: 0.0,
            name: name.into(),
        }
    }

    #[test]
    fn the_seed_matches_join_the_depth_and_the_report_counts_them() {
        let camera = PinholeCamera::new(300.0, 300.0, 159.5, 119.5, 320, 240).unwrap();
        let truth = Se3::exp(&Twist::new(0.05, 0.02, -0.03, 0.02, 0.03, -0.01));
        let (source, target) = (
            frame(&camera, &Se3::identity(), "source"),
            frame(&camera, &truth, "target"),
        );
        // Exact matches on a grid of source pixels with depth.
        let correspondences: Vec<Correspondence> = (0..240)
            .step_by(12)
            .flat_map(|v| (0..320).step_by(12).map(move |u| (u, v)))
            .filter_map(|(u, v)| {
                let z = f64::from(source.depth[v * 320 + u]);
                let p = camera.backproject(u as f64, v as f64, z);
                let q = truth.transform_point(&p);
                let pixel = camera.project(&q)?;
                (z > 0.0).then(|| Correspondence {
                    source_pixel: [u as f64, v as f64],
                    target_pixel: [pixel.x, pixel.y],
                    source_point: [p.x, p.y, p.z],
                    target_point: [q.x, q.y, q.z],
                    confidence: 1.0,
                })
            })
            .collect();
        let matches = pixel_matches(&correspondences);
        let seed = truth * Se3::exp(&Twist::new(0.02, -0.01, 0.01, -0.01, 0.01, 0.02));
        for term in [MatchTerm::Epipolar, MatchTerm::Reprojection] {
            for weight in [0.0, 1.0] {
                let settings = DenseRefinement {
                    match_weight: weight,
                    match_term: term,
                    ..DenseRefinement::default()
                };
                let (pose, report) = refine_pose(&source, &target, &seed, &matches, &settings);
                assert!(report.applied, "{term:?} {weight}: {report:?}");
                assert_eq!(report.matches > 0, weight > 0.0, "{term:?} {weight}");
                let e = pose_error(&pose, &truth).unwrap();
                assert!(e.rotation_deg < 0.05 && e.translation_cm < 0.2, "{e:?}");
            }
        }
        // Without matches the refinement is the depth's alone.
        let (_, report) = refine_pose(&source, &target, &seed, &[], &DenseRefinement::default());
        assert_eq!(report.matches, 0);
    }
}
