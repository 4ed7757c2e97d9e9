//! The test-time registration path on rendered frames and on degenerate input.

use anchorreg::RegisterError;
use anchorreg::export::report::{PairReport, REPORT_SCHEMA_VERSION};
use anchorreg::{Registrar, RegistrarConfig, RegistrationStatus};
use anchorreg_geometry::metrics::pose_error;
use anchorreg_network::{FeatureNetwork, NetworkConfig};
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};

fn frames() -> (RgbdFrame, RgbdFrame) {
    let settings = RenderSettings::square(128).unwrap();
    let scene =
        SyntheticSequence::generate(5, 12, &settings, &SequenceConfig::for_image(128, 128), None)
            .unwrap();
    (scene.frame(0).unwrap(), scene.frame(10).unwrap())
}

fn registrar() -> Registrar {
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), tch::Device::Cpu, 0).unwrap();
    Registrar::new(net, RegistrarConfig::default())
}

#[test]
fn a_rendered_pair_gives_a_finite_pose_and_consistent_correspondences() {
    let (source, target) = frames();
    let result = registrar().register(&source, &target).unwrap();
    let pose = result.t_ij;
    assert!(pose.translation.iter().all(|v| v.is_finite()));
    assert!((0.0..=1.0).contains(&result.confidence));
    assert!(!result.correspondences.is_empty());
    for pair in result.correspondences.windows(2) {
        assert!(
            pair[0].confidence >= pair[1].confidence,
            "not sorted by confidence"
        );
    }
    for c in &result.correspondences {
        assert!(c.source_point[2] > 0.0 && c.target_point[2] > 0.0);
        assert!(c.target_pixel.iter().all(|v| v.is_finite()));
        assert!(c.source_pixel[0] >= -0.5 && c.source_pixel[0] <= f64::from(source.camera.width));
    }
}

#[test]
fn registering_a_frame_to_itself_recovers_the_identity() {
    let (source, _) = frames();
    let result = registrar().register(&source, &source).unwrap();
    let pose = result.t_ij;
    assert!(
        pose.translation.norm() < 0.05,
        "translation {}",
        pose.translation.norm()
    );
    assert!(pose.rotation.log().norm().to_degrees() < 3.0);
    assert!(result.inlier_fraction > 0.5);
}

#[test]
fn a_frame_without_valid_depth_is_a_clear_error() {
    let (source, mut target) = frames();
    target.depth.iter_mut().for_each(|d| *d = 0.0);
    match registrar().register(&source, &target) {
        Err(RegisterError::Data { reason }) => {
            assert!(reason.contains("no valid depth"), "{reason}")
        }
        other => panic!("expected a data error, got {other:?}"),
    }
}

#[test]
fn a_blank_image_gets_a_lower_confidence_than_the_textured_pair() {
    // The default model: an untrained network's confidences carry no meaning.
    let registrar = anchorreg::default_model::registrar(RegistrarConfig::default()).unwrap();
    let (source, mut target) = frames();
    let textured = registrar.register(&source, &target).unwrap();
    target.color.iter_mut().for_each(|c| *c = 128);
    let blank = registrar.register(&source, &target).unwrap();
    eprintln!(
        "confidence: textured {:.3}, blank {:.3} ({:?})",
        textured.confidence, blank.confidence, blank.status
    );
    assert!(blank.t_ij.to_matrix4().iter().all(|v| v.is_finite()));
    // Appearance gone, the confidence drops; what confidence is left is earned by the
    // depth (the distance embedding), so the pose it vouches for must still be roughly
    // right (measured: confidence 0.98 textured, 0.58 blank at 5.6 deg / 7.1 cm).
    assert!(
        blank.confidence < 0.8 * textured.confidence,
        "blank {} against textured {}",
        blank.confidence,
        textured.confidence
    );
    let truth = source.ground_truth_to(&target).unwrap();
    let error = pose_error(&blank.t_ij, &truth).unwrap();
    eprintln!("blank: {error:?}");
    if blank.confidence > 0.3 {
        assert!(
            error.rotation_deg < 10.0 && error.translation_cm < 20.0,
            "confidence {} for {error:?}",
            blank.confidence
        );
    }
}

#[test]
fn no_correspondence_left_is_a_failed_registration_not_an_identity_estimate() {
    let (source, target) = frames();
    let config = RegistrarConfig {
        // No correspondence reaches a confidence above 1.
        min_confidence: 1.5,
        ..RegistrarConfig::default()
    };
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), tch::Device::Cpu, 0).unwrap();
    let result = Registrar::new(net, config)
        .register(&source, &target)
        .unwrap();
    match &result.status {
        RegistrationStatus::Failed { reason } => {
            assert!(
                reason.contains("weighted Kabsch on 0 correspondences"),
                "{reason}"
            )
        }
        other => panic!("expected a failed registration, got {other:?}"),
    }
    assert_eq!(result.confidence, 0.0);
    assert!(result.correspondences.is_empty());
    let report = serde_json::to_value(PairReport::new(&result)).unwrap();
    assert_eq!(report["status"], "failed");
    assert_eq!(report["schema_version"], REPORT_SCHEMA_VERSION);
    assert!(report["reason"].as_str().unwrap().contains("Kabsch"));
}

#[test]
fn registrations_from_several_threads_equal_those_one_after_another() {
    let (source, target) = frames();
    let registrar = registrar();
    let matrix = |r: anchorreg::Registration| r.t_ij.to_matrix4();
    let sequential: Vec<_> = (0..3)
        .map(|_| matrix(registrar.register(&source, &target).unwrap()))
        .collect();
    let parallel: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..3)
            .map(|_| scope.spawn(|| matrix(registrar.register(&source, &target).unwrap())))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    // Bit for bit: the threads take turns on the network and the coarse buffers.
    assert_eq!(sequential, parallel);
    assert!(sequential.windows(2).all(|w| w[0] == w[1]));
}

/// Rendered pairs with ground truth: four scenes, 10 frames apart.
fn rendered_pairs() -> Vec<(RgbdFrame, RgbdFrame)> {
    let settings = RenderSettings::square(128).unwrap();
    (0..4)
        .map(|seed| {
            let scene = SyntheticSequence::generate(
                20 + seed,
                12,
                &settings,
                &SequenceConfig::for_image(128, 128),
                None,
            )
            .unwrap();
            (scene.frame(0).unwrap(), scene.frame(10).unwrap())
        })
        .collect()
}

#[test]
fn the_test_time_inner_iterations_keep_the_default_models_pose_near_the_truth() {
    // 128 x 128 input keeps the test fast; the option does not depend on the size.
    let paper_config = RegistrarConfig {
        image_size: 128,
        ..RegistrarConfig::default()
    };
    let mut registrar = anchorreg::default_model::registrar(paper_config).unwrap();
    let (mut paper_error, mut refined_error) = ((0.0, 0.0), (0.0, 0.0));
    for (source, target) in rendered_pairs() {
        let truth = source.ground_truth_to(&target).unwrap();
        registrar.set_config(paper_config);
        let paper = registrar.register(&source, &target).unwrap();
        assert_eq!(paper.times.inner, 0.0);
        registrar.set_config(RegistrarConfig {
            inner_iterations: 2,
            ..paper_config
        });
        let refined = registrar.register(&source, &target).unwrap();
        assert!(refined.times.inner > 0.0);
        assert_eq!(refined.status, RegistrationStatus::Ok);
        // The correspondences and the confidence are those of the paper's path.
        assert_eq!(refined.correspondences, paper.correspondences);
        assert_eq!(refined.confidence, paper.confidence);
        let p = pose_error(&paper.t_ij, &truth).unwrap();
        let r = pose_error(&refined.t_ij, &truth).unwrap();
        let (pr, pt, rr, rt) = (
            p.rotation_deg,
            p.translation_cm,
            r.rotation_deg,
            r.translation_cm,
        );
        eprintln!("paper {pr:.3} deg {pt:.2} cm; inner {rr:.3} deg {rt:.2} cm");
        paper_error = (paper_error.0 + pr, paper_error.1 + pt);
        refined_error = (refined_error.0 + rr, refined_error.1 + rt);
    }
    // Measured (summed over the four pairs): the paper's path 1.20 deg / 6.19 cm, two
    // inner iterations 2.51 deg / 16.66 cm. The option does not improve the default model's
    // pose (docs/method.md, "Test-time outcomes and threads"), which is why it is off by
    // default; the test holds what it does do: it moves the pose, and keeps it within
    // 1.5 times its measured error of the truth.
    assert!(
        refined_error != paper_error,
        "the inner iterations left every pose unchanged"
    );
    assert!(
        refined_error.0 < 3.8 && refined_error.1 < 25.0,
        "summed errors: inner iterations {refined_error:?}, the paper's path {paper_error:?}"
    );
    assert!(
        paper_error.0 < 1.8 && paper_error.1 < 9.3,
        "summed errors of the paper's path {paper_error:?}"
    );
}

#[test]
fn a_sequence_in_memory_gives_the_poses_of_the_frame_by_frame_registration() {
    use anchorreg::registrar::register_frames;
    let settings = RenderSettings::square(64).unwrap();
    let scene =
        SyntheticSequence::generate(6, 8, &settings, &SequenceConfig::for_image(64, 64), None)
            .unwrap();
    let frames: Vec<RgbdFrame> = [0, 3, 6].iter().map(|&k| scene.frame(k).unwrap()).collect();
    let registrar = registrar();
    let poses = registrar.register_sequence(&frames).unwrap();
    let mut pairs = Vec::new();
    let streamed = register_frames(
        &registrar,
        frames.len(),
        |k| Ok(frames[k].clone()),
        |edge| pairs.push((edge.i, edge.j)),
    )
    .unwrap();
    assert_eq!(pairs, [(0, 1), (0, 2), (1, 2)]);
    assert_eq!(poses, streamed.poses);
    // Frame 0 carries the gauge: the identity up to rounding.
    assert!(poses[0].translation.norm() < 1e-9);
    assert!(poses[0].rotation.log().norm() < 1e-9);
    assert!(matches!(
        registrar.register_sequence(&frames[..1]),
        Err(RegisterError::Data { .. })
    ));
}

#[test]
fn features_computed_once_per_frame_give_the_pairwise_registration() {
    let registrar = anchorreg::default_model::registrar(RegistrarConfig {
        image_size: 128,
        ..RegistrarConfig::default()
    })
    .unwrap();
    for (k, (source, target)) in rendered_pairs().into_iter().enumerate() {
        let pairwise = registrar.register(&source, &target).unwrap();
        let a = registrar.frame_features(source.clone()).unwrap();
        let b = registrar.frame_features(target.clone()).unwrap();
        let reused = registrar.register_features(&a, &b).unwrap();
        // The backbone runs per frame instead of in pairs: float rounding only.
        let moved = pose_error(&reused.t_ij, &pairwise.t_ij).unwrap();
        assert!(
            moved.rotation_deg < 1e-3 && moved.translation_cm < 1e-3,
            "pair {k}: {moved:?}"
        );
        assert_eq!(reused.status, pairwise.status, "pair {k}");
        assert_eq!(
            reused.correspondences.len(),
            pairwise.correspondences.len(),
            "pair {k}"
        );
        // The reverse pair reuses the same features.
        let back = registrar.register_features(&b, &a).unwrap();
        let there_and_back = pose_error(
            &(back.t_ij * reused.t_ij),
            &anchorreg_geometry::Se3::identity(),
        )
        .unwrap();
        assert!(
            there_and_back.rotation_deg < 2.0,
            "pair {k}: {there_and_back:?}"
        );
    }
    // A frame the network cannot take is refused when its features are asked for.
    let (mut small, _) = frames();
    small.camera.width = 16;
    assert!(matches!(
        registrar.frame_features(small),
        Err(RegisterError::Data { .. })
    ));
}

#[test]
fn block_candidates_with_every_block_give_the_all_pairs_pose_and_few_stay_near_the_truth() {
    // 128 x 128 input: a 32 x 32 coarse grid, 16 x 16 = 256 blocks of 2 x 2 cells.
    let all_pairs = RegistrarConfig {
        image_size: 128,
        ..RegistrarConfig::default()
    };
    let mut registrar = anchorreg::default_model::registrar(all_pairs).unwrap();
    let mut few_error = (0.0, 0.0);
    for (source, target) in rendered_pairs() {
        let truth = source.ground_truth_to(&target).unwrap();
        registrar.set_config(all_pairs);
        let exact = registrar.register(&source, &target).unwrap();
        registrar.set_config(RegistrarConfig {
            coarse_candidate_blocks: Some(256),
            ..all_pairs
        });
        let every = registrar.register(&source, &target).unwrap();
        // The sparse plan over every pair is the dense one up to f32 rounding.
        let gap = pose_error(&every.t_ij, &exact.t_ij).unwrap();
        assert!(
            gap.rotation_deg < 1e-2 && gap.translation_cm < 1e-2,
            "every block a candidate: {gap:?} from the all-pairs pose"
        );
        assert_eq!(every.correspondences.len(), exact.correspondences.len());
        registrar.set_config(RegistrarConfig {
            coarse_candidate_blocks: Some(16),
            ..all_pairs
        });
        let few = registrar.register(&source, &target).unwrap();
        assert_eq!(few.status, RegistrationStatus::Ok);
        let e = pose_error(&few.t_ij, &truth).unwrap();
        eprintln!(
            "16 blocks: {:.3} deg {:.2} cm",
            e.rotation_deg, e.translation_cm
        );
        few_error = (few_error.0 + e.rotation_deg, few_error.1 + e.translation_cm);
    }
    eprintln!("16 blocks, summed over the pairs: {few_error:?}");
    // Measured: 1.10 deg / 5.85 cm summed (the all-pairs path: 1.20 / 6.19, the test
    // above); held within 1.5 times that.
    assert!(
        few_error.0 < 1.7 && few_error.1 < 8.8,
        "summed errors with 16 candidate blocks: {few_error:?}"
    );
}
