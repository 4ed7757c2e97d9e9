//! Pair lists (`SCENE ID_I ID_J` and the SuperGlue ScanNet formats): `parse_pair_list`
//! must not panic, and what it accepts must name a scene, keep the file's line order and
//! carry only rigid reference poses. A `SCENE ID_I ID_J` line written back from an
//! accepted entry must read back the same.

#![no_main]

use std::path::Path;

use anchorreg_rgbd::sampling::parse_pair_list;
use libfuzzer_sys::fuzz_target;
use nalgebra::Matrix3;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz-pairs.txt");

    let Ok(entries) = parse_pair_list(&text, path) else {
        return;
    };
    let mut last_line = 0;
    for e in &entries {
        assert!(!e.scene.is_empty());
        assert!(!e.scene.chars().any(char::is_whitespace), "{:?}", e.scene);
        assert!(e.line > last_line, "lines out of order");
        last_line = e.line;
        if let Some(pose) = &e.relative_pose {
            let r = pose.rotation.matrix();
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-6);
            assert!(pose.translation.iter().all(|v| v.is_finite()));
        }
    }
    let written: String = entries
        .iter()
        .map(|e| format!("{} {} {}\n", e.scene, e.frame_i, e.frame_j))
        .collect();
    let back = parse_pair_list(&written, path)
        .unwrap_or_else(|e| panic!("written pair list does not read back: {e}\n{written}"));
    assert_eq!(back.len(), entries.len());
    for (a, b) in entries.iter().zip(&back) {
        assert_eq!((&a.scene, a.frame_i, a.frame_j), (&b.scene, b.frame_i, b.frame_j));
    }
});
