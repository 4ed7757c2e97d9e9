//! Symmetries: the attention is equivariant to permutations of its tokens, and the anchor
//! distance embedding (hence `Z_i`) is invariant to a rigid motion of a frame's points and
//! anchors.

use anchorreg_network::embedding::{anchor_mean_distance, sinusoidal_encoding};
use anchorreg_network::{AttentionMode, FeatureNetwork, NetworkConfig};
use nalgebra::{Rotation3, Vector3};
use tch::{Device, Kind, Tensor};

use crate::common;

fn network(mode: AttentionMode) -> FeatureNetwork {
    let mut config = NetworkConfig::default();
    config.attention.mode = mode;
    FeatureNetwork::with_seed(&config, Device::Cpu, 41).unwrap()
}

#[test]
fn attention_is_permutation_equivariant_for_both_kernels() {
    let _generator = common::lock_generator();
    for mode in [AttentionMode::Softmax, AttentionMode::Linear] {
        let net = network(mode);
        tch::manual_seed(42);
        let opts = (Kind::Float, Device::Cpu);
        let tokens = Tensor::randn([2, 50, 128], opts);
        let embedding = sinusoidal_encoding(&Tensor::rand([2, 50], opts).g_mul_scalar(20.0), 64);
        let valid = Tensor::rand([2, 50], opts).gt(0.2);
        let perm = Tensor::randperm(50, (Kind::Int64, Device::Cpu));
        let out = tch::no_grad(|| {
            net.attention()
                .forward(&tokens, Some(&embedding), Some(&valid))
        })
        .unwrap();
        let permuted = tch::no_grad(|| {
            net.attention().forward(
                &tokens.index_select(1, &perm),
                Some(&embedding.index_select(1, &perm)),
                Some(&valid.index_select(1, &perm)),
            )
        })
        .unwrap();
        let diff = common::max_abs_diff(&out.index_select(1, &perm), &permuted);
        assert!(diff < 1e-4, "{mode:?}: {diff}");
        // And the output is not trivially permutation-invariant token by token.
        assert!(common::max_abs_diff(&out, &permuted) > 1e-2);
    }
}

/// Applies `x -> R x + t` to `[.., 3]` points.
fn rigid(points: &Tensor, rotation: &Tensor, translation: &Tensor) -> Tensor {
    points.matmul(&rotation.tr()) + translation
}

fn rotation_tensor(axis_angle: Vector3<f64>) -> Tensor {
    let m = Rotation3::from_scaled_axis(axis_angle).into_inner();
    let values: Vec<f32> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| m[(i, j)] as f32)
        .collect();
    Tensor::from_slice(&values).view([3, 3])
}

#[test]
fn mean_anchor_distance_is_invariant_to_rigid_motion() {
    let _generator = common::lock_generator();
    tch::manual_seed(43);
    let opts = (Kind::Float, Device::Cpu);
    let points = Tensor::randn([1, 100, 3], opts);
    let anchors = Tensor::randn([1, 7, 3], opts);
    let valid = Tensor::ones([1, 7], opts);
    let r = rotation_tensor(Vector3::new(0.3, -1.2, 2.0));
    let t = Tensor::from_slice(&[1.5f32, -0.5, 3.0]);
    let rho = anchor_mean_distance(&points, &anchors, &valid).unwrap();
    let moved =
        anchor_mean_distance(&rigid(&points, &r, &t), &rigid(&anchors, &r, &t), &valid).unwrap();
    assert!(common::max_abs_diff(&rho, &moved) < 1e-4);
    // Moving the anchors alone does change it.
    let shifted = anchor_mean_distance(&points, &(&anchors + 0.5), &valid).unwrap();
    assert!(common::max_abs_diff(&rho, &shifted) > 1e-2);
}

#[test]
fn fine_features_are_invariant_to_a_rigid_motion_of_one_frame() {
    let _generator = common::lock_generator();
    let net = network(AttentionMode::Linear);
    tch::manual_seed(44);
    let images = common::images(2, 64);
    let g = common::geometry(2, 64, 6);
    let features = tch::no_grad(|| net.extract(&images, false))
        .unwrap()
        .features;
    let z = tch::no_grad(|| net.refine(&features, Some(&g.view()))).unwrap();

    // Move frame 1's points and anchors rigidly; frame 0 stays.
    let r = rotation_tensor(Vector3::new(-2.5, 0.4, 0.9));
    let t = Tensor::from_slice(&[-0.7f32, 2.0, 0.3]);
    let h = 32;
    let pts1 = g.points.get(1).view([3, h * h]).tr();
    let moved1 = rigid(&pts1, &r, &t).tr().view([1, 3, h, h]);
    let points = Tensor::cat(&[g.points.narrow(0, 0, 1), moved1], 0);
    let anchors = Tensor::cat(
        &[
            g.anchors.narrow(0, 0, 1),
            rigid(&g.anchors.narrow(0, 1, 1), &r, &t),
        ],
        0,
    );
    let moved = anchorreg_network::AnchorGeometry {
        points: &points,
        point_valid: Some(&g.point_valid),
        anchors: &anchors,
        anchor_valid: Some(&g.anchor_valid),
    };
    let z_moved = tch::no_grad(|| net.refine(&features, Some(&moved))).unwrap();
    let diff = common::max_abs_diff(&z, &z_moved);
    assert!(diff < 1e-3, "{diff}");

    // Without the embedding's invariance the output would move: scaling the scene does.
    let scaled_points = &g.points * 1.7;
    let scaled_anchors = &g.anchors * 1.7;
    let scaled = anchorreg_network::AnchorGeometry {
        points: &scaled_points,
        point_valid: Some(&g.point_valid),
        anchors: &scaled_anchors,
        anchor_valid: Some(&g.anchor_valid),
    };
    let z_scaled = tch::no_grad(|| net.refine(&features, Some(&scaled))).unwrap();
    assert!(common::max_abs_diff(&z, &z_scaled) > 1e-3);
}
