//! The image readers `read_color`, `read_depth` and `image_size` (PNG and JPEG, format
//! guessed from the content), fed through a file as the loaders feed them. None may
//! panic or allocate without bound; an accepted image must hold exactly
//! `width * height` pixels and agree with the header size `image_size` reports.

#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use anchorreg_rgbd::loaders::image_io::{image_size, read_color, read_depth};
use libfuzzer_sys::fuzz_target;

/// One scratch file per fuzzing process, in RAM where the system has `/dev/shm`.
fn scratch() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let shm = PathBuf::from("/dev/shm");
        let dir = if shm.is_dir() { shm } else { std::env::temp_dir() };
        dir.join(format!("anchorreg-fuzz-image-{}.png", std::process::id()))
    })
}

fuzz_target!(|data: &[u8]| {
    let path = scratch();
    std::fs::write(path, data).expect("write the scratch image");

    let size = image_size(path);
    if let Ok(img) = read_color(path) {
        assert_eq!(img.data.len(), 3 * img.width as usize * img.height as usize);
        if let Ok(size) = &size {
            assert_eq!(*size, (img.width, img.height));
        }
    }
    if let Ok(img) = read_depth(path) {
        assert_eq!(img.data.len(), img.width as usize * img.height as usize);
        if let Ok(size) = &size {
            assert_eq!(*size, (img.width, img.height));
        }
    }
});
