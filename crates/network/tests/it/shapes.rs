//! Output shapes of the feature network for 128x128 and 256x256 clips of 2 and 6 frames,
//! and of the window refinement.

use anchorreg_network::{FeatureNetwork, NetworkConfig, NetworkError};
use tch::{Device, Kind, Tensor};

use crate::common;

fn check_shapes(frames: i64, size: i64) {
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 11).unwrap();
    let images = common::images(frames, size);
    let geometry = common::geometry(frames, size, 16);
    let out = tch::no_grad(|| net.forward_t(&images, Some(&geometry.view()), false)).unwrap();
    let (h2, h4) = (size / 2, size / 4);
    assert_eq!(out.backbone.fine.size(), vec![frames, 64, h2, h2]);
    assert_eq!(out.backbone.coarse.size(), vec![frames, 64, h4, h4]);
    assert_eq!(out.backbone.features.size(), vec![frames, 128, h4, h4]);
    assert_eq!(out.fine.size(), vec![frames, 128, h2, h2]);
    assert_eq!(out.coarse_descriptors.size(), vec![frames, 128, h4, h4]);
    assert_eq!(out.fine_descriptors.size(), vec![frames, 128, h2, h2]);
    assert_eq!(out.fine.isfinite().all().int64_value(&[]), 1);
    // Descriptors have unit norm over channels.
    let norms = out
        .fine_descriptors
        .square()
        .sum_dim_intlist([1].as_slice(), false, Kind::Float)
        .sqrt();
    assert!(common::max_abs_diff(&norms, &norms.ones_like()) < 1e-4);
}

#[test]
fn two_frames_at_128() {
    let _generator = common::lock_generator();
    check_shapes(2, 128);
}

#[test]
fn six_frames_at_128() {
    let _generator = common::lock_generator();
    check_shapes(6, 128);
}

#[test]
fn two_frames_at_256() {
    let _generator = common::lock_generator();
    check_shapes(2, 256);
}

#[test]
fn six_frames_at_256() {
    let _generator = common::lock_generator();
    check_shapes(6, 256);
}

#[test]
fn windows_around_anchors_have_window_shape_and_mask_the_border() {
    let _generator = common::lock_generator();
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 12).unwrap();
    let images = common::images(2, 64);
    let geometry = common::geometry(2, 64, 4);
    let features = tch::no_grad(|| net.extract(&images, false))
        .unwrap()
        .features;
    // Anchor pixels on the 32x32 grid; (0, 0) puts half of its window outside.
    let centers = Tensor::from_slice(&[0i64, 0, 10, 12, 31, 31, 5, 20, 16, 16, 3, 29, 8, 8, 30, 1])
        .view([2, 4, 2]);
    let windows =
        tch::no_grad(|| net.refine_windows(&features, Some(&geometry.view()), &centers, 5))
            .unwrap();
    assert_eq!(windows.features.size(), vec![2, 4, 128, 5, 5]);
    assert_eq!(windows.valid.size(), vec![2, 4, 5, 5]);
    assert_eq!(windows.pixels.size(), vec![2, 4, 5, 5, 2]);
    // The window at (0, 0): rows and columns -2 and -1 are outside, 3x3 = 9 pixels inside.
    let inside = windows
        .valid
        .get(0)
        .get(0)
        .to_kind(Kind::Int64)
        .sum(Kind::Int64);
    assert_eq!(inside.int64_value(&[]), 9);
    // The centre pixel of every window is the anchor pixel.
    let centre = windows.pixels.select(2, 2).select(2, 2);
    assert!(centre.equal(&centers));
    let descriptors = net.fine_descriptors(&windows.features).unwrap();
    assert_eq!(descriptors.size(), vec![2, 4, 128, 5, 5]);
}

#[test]
fn window_centre_outside_the_map_is_a_typed_error() {
    let _generator = common::lock_generator();
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 13).unwrap();
    let features = Tensor::zeros([1, 128, 16, 16], (Kind::Float, Device::Cpu));
    let centers = Tensor::from_slice(&[3i64, 3, 32, 4]).view([1, 2, 2]);
    let geometry = common::geometry(1, 64, 3);
    match net.refine_windows(&features, Some(&geometry.view()), &centers, 3) {
        Err(NetworkError::InputValue {
            name: "centers",
            reason,
        }) => {
            assert!(reason.contains("anchor 1 of frame 0"), "{reason}")
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn missing_geometry_with_distance_embedding_is_a_typed_error() {
    let _generator = common::lock_generator();
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 14).unwrap();
    let images = common::images(2, 64);
    assert!(matches!(
        net.forward_t(&images, None, false),
        Err(NetworkError::InputValue {
            name: "geometry",
            ..
        })
    ));
    let ablation = FeatureNetwork::with_seed(
        &NetworkConfig::without_distance_embedding(),
        Device::Cpu,
        14,
    )
    .unwrap();
    let out = tch::no_grad(|| ablation.forward_t(&images, None, false)).unwrap();
    assert_eq!(out.fine.size(), vec![2, 128, 32, 32]);
}

#[test]
fn mismatched_point_grid_is_a_shape_error() {
    let _generator = common::lock_generator();
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 15).unwrap();
    let images = common::images(2, 64);
    let geometry = common::geometry(2, 32, 4);
    match net.forward_t(&images, Some(&geometry.view()), false) {
        Err(NetworkError::InputShape { name, .. }) => assert_eq!(name, "points"),
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn invalid_pixels_may_hold_nan_points_but_valid_ones_may_not() {
    let _generator = common::lock_generator();
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 16).unwrap();
    let images = common::images(2, 64);
    let g = common::geometry(2, 64, 4);
    let features = tch::no_grad(|| net.extract(&images, false))
        .unwrap()
        .features;
    let z = tch::no_grad(|| net.refine(&features, Some(&g.view()))).unwrap();
    let invalid = g.point_valid.logical_not().unsqueeze(1);
    let nan_points = g.points.masked_fill(&invalid, f64::NAN);
    let with_nan = anchorreg_network::AnchorGeometry {
        points: &nan_points,
        ..g.view()
    };
    let z_nan = tch::no_grad(|| net.refine(&features, Some(&with_nan))).unwrap();
    assert!(common::bit_equal(&z, &z_nan));

    let all_nan = g.points.full_like(f64::NAN);
    let bad = anchorreg_network::AnchorGeometry {
        points: &all_nan,
        ..g.view()
    };
    assert!(matches!(
        net.refine(&features, Some(&bad)),
        Err(NetworkError::InputValue { name: "points", .. })
    ));
}

#[test]
fn frame_without_valid_anchors_gets_no_distance_embedding() {
    let _generator = common::lock_generator();
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 17).unwrap();
    let images = common::images(2, 64);
    let g = common::geometry(2, 64, 4);
    let features = tch::no_grad(|| net.extract(&images, false))
        .unwrap()
        .features;
    // Frame 1 has no valid anchor ...
    let anchor_valid =
        Tensor::from_slice(&[true, true, true, true, false, false, false, false]).view([2, 4]);
    let no_anchor = anchorreg_network::AnchorGeometry {
        anchor_valid: Some(&anchor_valid),
        ..g.view()
    };
    let z = tch::no_grad(|| net.refine(&features, Some(&no_anchor))).unwrap();
    // ... which is the same as frame 1 having no valid point.
    let point_valid = Tensor::cat(
        &[
            g.point_valid.narrow(0, 0, 1),
            g.point_valid.narrow(0, 1, 1).zeros_like(),
        ],
        0,
    );
    let anchor_valid_0 =
        Tensor::from_slice(&[true, true, true, true, true, true, true, true]).view([2, 4]);
    let no_points = anchorreg_network::AnchorGeometry {
        point_valid: Some(&point_valid),
        anchor_valid: Some(&anchor_valid_0),
        ..g.view()
    };
    let z_ref = tch::no_grad(|| net.refine(&features, Some(&no_points))).unwrap();
    let diff = common::max_abs_diff(&z.get(1), &z_ref.get(1));
    assert!(diff < 1e-6, "{diff}");
    assert_eq!(z.isfinite().all().int64_value(&[]), 1);
}
