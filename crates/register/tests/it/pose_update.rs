//! The inner iteration's pose update against the paper's formula: with
//! `PoseUpdateForm::Paper` the GRU's twist moves the running pose, `T^{t+1} = T^t Exp(xi)`;
//! with `KabschRetraction` the same twist moves the Kabsch estimate, `T_K Exp(xi)`.

use anchorreg::bridge::Tape;
use anchorreg::pipeline::inner::{PairMatch, PoseUpdateForm, kabsch_pose, to_se3, update_pose};
use anchorreg_geometry::{Se3, So3};
use anchorreg_network::{FeatureNetwork, NetworkConfig};
use nalgebra::Vector3;
use tch::{Device, Kind, Tensor};

/// A pair whose soft correspondences (one 9x9 window, a near-permutation plan) put the
/// target at `truth` applied to the source.
fn pair(truth: &Se3) -> PairMatch {
    tch::manual_seed(3);
    let src = Tensor::rand([9, 3], (Kind::Double, Device::Cpu)) * 2.0 + 0.5;
    let rows: Vec<Vec<f64>> = Vec::<Vec<f64>>::try_from(&src).unwrap();
    let moved: Vec<f64> = rows
        .iter()
        .flat_map(|p| {
            let q = truth.transform_point(&nalgebra::Point3::new(p[0], p[1], p[2]));
            [q.x, q.y, q.z]
        })
        .collect();
    let plan = Tensor::eye(9, (Kind::Float, Device::Cpu)) * 0.9 + 0.01;
    PairMatch {
        i: 0,
        j: 1,
        plans: vec![plan],
        source: vec![src.to_kind(Kind::Float)],
        target: vec![Tensor::from_slice(&moved).view([9, 3]).to_kind(Kind::Float)],
    }
}

#[test]
fn the_paper_form_moves_the_running_pose_and_the_kabsch_form_the_kabsch_estimate() {
    let truth = Se3::new(
        So3::exp(&Vector3::new(0.05, -0.1, 0.08)),
        Vector3::new(0.1, -0.05, 0.2),
    );
    let current = Se3::new(
        So3::exp(&Vector3::new(0.0, -0.05, 0.02)),
        Vector3::new(0.02, 0.0, 0.1),
    );
    let pair = pair(&truth);
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 0).unwrap();
    // A head with weights of order 0.3 instead of the training initialisation's 1e-3, so
    // that the twist is large enough to tell the two forms apart.
    tch::manual_seed(4);
    tch::no_grad(|| {
        for (name, mut var) in net.var_store().variables() {
            if name.starts_with("pose_gru.head.") {
                var.copy_(&(Tensor::randn(var.size(), (Kind::Float, Device::Cpu)) * 0.3));
            }
        }
    });
    let gru = net.pose_gru();
    let run = |form: PoseUpdateForm| {
        let mut tape = Tape::new();
        let mut hidden = gru.initial_hidden(1);
        let (r, t) = update_pose(&mut tape, gru, &mut hidden, &pair, &current, true, form)
            .unwrap()
            .unwrap();
        to_se3(&r, &t).unwrap()
    };
    let mut tape = Tape::new();
    let (r, t) = kabsch_pose(&mut tape, &pair).unwrap();
    let kabsch = to_se3(&r, &t).unwrap();
    assert!(
        kabsch.local(&truth).norm() < 1e-4,
        "the Kabsch pose is the truth"
    );

    // Both forms see the same observation, so the GRU gives one twist xi; the Kabsch form
    // reveals it as Log(inv(T_K) T_K Exp(xi)).
    let kabsch_form = run(PoseUpdateForm::KabschRetraction);
    let xi = kabsch.local(&kabsch_form);
    assert!(
        xi.norm() > 1e-2,
        "twist {xi:?} too small to tell the forms apart"
    );
    let paper_form = run(PoseUpdateForm::Paper);
    let expected = current.retract(&xi);
    let error = expected.local(&paper_form).norm();
    assert!(error < 1e-4, "T^t Exp(xi) is off by {error}");
    // The two forms differ by where the twist is applied.
    assert!(kabsch_form.local(&paper_form).norm() > 1e-2);
}
