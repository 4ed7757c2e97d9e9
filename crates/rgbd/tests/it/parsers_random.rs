//! Seeded random text through every text parser: none may panic, and what they accept
//! keeps the loaders' invariants. A quick, deterministic companion of the cargo-fuzz
//! target in `crates/rgbd/fuzz` (which runs outside the test suite).

use std::path::Path;

use anchorreg_rgbd::loaders::text::{
    parse_intrinsics_user, parse_intrinsics3, parse_intrinsics4, parse_pose, parse_tum_list,
    parse_tum_trajectory,
};
use anchorreg_rgbd::sampling::parse_pair_list;
use nalgebra::Matrix3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Tokens that look like the files' contents, plus troublemakers.
const TOKENS: &[&str] = &[
    "0",
    "1",
    "-1",
    "0.5",
    "570.342205",
    "1e-3",
    "-inf",
    "inf",
    "nan",
    "NaN",
    "1e309",
    "-0",
    "1305031102.1658",
    "rgb/1.png",
    "scene0707_00",
    "scene0711_00_frame-001680.jpg",
    "scans_test/scene0712_01/color/15.jpg",
    "#",
    "x",
    ",",
    "é",
    "日本",
    "\t",
    "  ",
    "\n",
    "\r\n",
    "\u{0}",
    "0.7071068",
    "0 0 0 1",
    "+",
    ".",
    "e",
];

fn random_text(rng: &mut ChaCha8Rng) -> String {
    let n = rng.random_range(0..60);
    let mut s = String::new();
    for _ in 0..n {
        s.push_str(TOKENS[rng.random_range(0..TOKENS.len())]);
        if rng.random_bool(0.7) {
            s.push(' ');
        }
    }
    s
}

fn valid_pose_text(rng: &mut ChaCha8Rng) -> String {
    // A rotation about z plus noise in the printed digits.
    let a: f64 = rng.random_range(-3.1..3.1);
    let (c, s) = (a.cos(), a.sin());
    format!(
        "{c:.6} {:.6} 0 1.5\n{s:.6} {c:.6} 0 -2\n0 0 1 0.25\n0 0 0 1\n",
        -s
    )
}

#[test]
fn random_text_never_panics_and_accepted_values_are_sane() {
    let mut rng = ChaCha8Rng::seed_from_u64(20240607);
    let path = Path::new("random.txt");
    let mut accepted_poses = 0;
    for case in 0..3000 {
        let text = if case % 10 == 0 {
            valid_pose_text(&mut rng)
        } else {
            random_text(&mut rng)
        };
        if let Ok(Some(pose)) = parse_pose(&text, path) {
            accepted_poses += 1;
            let r = pose.rotation.matrix();
            assert!(
                (r.transpose() * r - Matrix3::identity()).norm() < 1e-9,
                "{text:?}"
            );
        }
        for k in [
            parse_intrinsics3(&text, path),
            parse_intrinsics4(&text, path),
            parse_intrinsics_user(&text, path),
        ]
        .into_iter()
        .flatten()
        {
            assert!(
                k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite(),
                "{text:?}"
            );
        }
        if let Ok(rows) = parse_tum_list(&text, path) {
            assert!(rows.iter().all(|r| r.timestamp.is_finite()), "{text:?}");
        }
        if let Ok(rows) = parse_tum_trajectory(&text, path) {
            assert!(
                rows.iter()
                    .all(|(t, p)| t.is_finite() && p.translation.iter().all(|v| v.is_finite()))
            );
        }
        let _ = parse_pair_list(&text, path);
    }
    // The valid-pose cases must all be accepted.
    assert!(accepted_poses >= 300, "{accepted_poses}");
}
