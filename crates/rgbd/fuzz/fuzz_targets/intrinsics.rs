//! Intrinsics files: the user reader `parse_intrinsics` (JSON, Open3D JSON, `fx fy cx cy`,
//! 3x3 K), the 3DMatch `camera-intrinsics.txt` reader (`parse_intrinsics3`), ScanNet's
//! 4x4 `intrinsic_*.txt` (`parse_intrinsics4`) and the TUM text form
//! (`parse_intrinsics_user`). None may panic; whatever they accept must be a usable
//! pinhole (finite, positive focal lengths), and an accepted user file must give a camera
//! for the size it states and read back the same from its `fx fy cx cy` text.

#![no_main]

use std::path::Path;

use anchorreg_rgbd::loaders::text::{
    Intrinsics, parse_intrinsics3, parse_intrinsics4, parse_intrinsics_user,
};
use anchorreg_rgbd::user::intrinsics::parse_intrinsics;
use libfuzzer_sys::fuzz_target;

fn check(k: &Intrinsics) {
    assert!(k.fx.is_finite() && k.fy.is_finite() && k.fx > 0.0 && k.fy > 0.0, "{k:?}");
    assert!(k.cx.is_finite() && k.cy.is_finite(), "{k:?}");
}

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz-intrinsics.txt");

    for k in [
        parse_intrinsics3(&text, path),
        parse_intrinsics4(&text, path),
        parse_intrinsics_user(&text, path),
    ]
    .into_iter()
    .flatten()
    {
        check(&k);
    }

    if let Ok(k) = parse_intrinsics(&text, path) {
        assert!(k.validate().is_ok(), "accepted but invalid: {k:?}");
        if let (Some(w), Some(h)) = (k.width, k.height) {
            let camera = k.camera(w, h);
            assert!(camera.is_ok(), "{k:?} gives no {w}x{h} camera: {camera:?}");
        }
        // Round trip through the one-line text form (`{}` prints the shortest string that
        // reads back as the same f64).
        let line = format!("{} {} {} {}\n", k.fx, k.fy, k.cx, k.cy);
        let back = parse_intrinsics(&line, path)
            .unwrap_or_else(|e| panic!("`{line}` of accepted {k:?} does not read back: {e}"));
        assert_eq!(
            (back.fx, back.fy, back.cx, back.cy),
            (k.fx, k.fy, k.cx, k.cy)
        );
    }
});
