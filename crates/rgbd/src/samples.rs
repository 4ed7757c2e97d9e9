//! Where the real RGB-D samples live: the small excerpts kept in the repository under
//! `<workspace root>/data/samples/` (see its `README.md` for sources and licences), and
//! the larger optional data a checkout may have beside it in `../shared/data/`.
//!
//! Paths are resolved from this crate's `CARGO_MANIFEST_DIR` at compile time, so they
//! point into the source tree the crate was built from; they are meant for tests, doc
//! tests, benchmarks and examples, not for an installed program.
//!
//! ```
//! use anchorreg_rgbd::samples::{SUN3D_OFFICE_FRAGMENT, sample_dir};
//!
//! let dir = sample_dir(SUN3D_OFFICE_FRAGMENT);
//! assert!(dir.join("camera-intrinsics.txt").is_file());
//! ```

use std::path::PathBuf;

/// 50 SUN3D frames (003160..003209) in the 3DMatch layout, with poses.
pub const SUN3D_OFFICE_FRAGMENT: &str = "sun3d-office-fragment";

/// The first 10 frames of TUM RGB-D fr1/xyz in the TUM layout, with ground truth.
pub const TUM_FR1_XYZ_10: &str = "tum-fr1-xyz-10";

/// TUM RGB-D fr1/rpy (every second frame, 362 frames): optional, in `../shared/data`.
pub const TUM_FR1_RPY: &str = "tum-fr1-rpy";

/// The optional data sets [`optional_shared_dir`] may look for.
pub const OPTIONAL_SHARED: &[&str] = &[TUM_FR1_RPY];

/// Whether `name` is one of the optional data sets ([`OPTIONAL_SHARED`]).
pub fn is_optional_shared(name: &str) -> bool {
    OPTIONAL_SHARED.contains(&name)
}

/// The workspace root (two levels above this crate's manifest).
fn workspace_root() -> PathBuf {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    manifest
        .parent()
        .and_then(|p| p.parent())
        .map(PathBuf::from)
        .unwrap_or(manifest)
}

/// The root of the samples kept in the repository: `<workspace root>/data/samples`.
pub fn samples_root() -> PathBuf {
    workspace_root().join("data").join("samples")
}

/// The directory of the sample `name` (e.g. [`SUN3D_OFFICE_FRAGMENT`]):
/// `<workspace root>/data/samples/<name>`. The path is returned whether or not it exists.
pub fn sample_dir(name: &str) -> PathBuf {
    samples_root().join(name)
}

/// The directory of the larger optional data set `name` in
/// `<workspace root>/../shared/data/<name>`, or `None` where it is absent. Only
/// [`TUM_FR1_RPY`] is looked for there; any other name panics, since data a test needs
/// belongs in `data/samples`.
pub fn optional_shared_dir(name: &str) -> Option<PathBuf> {
    assert!(
        OPTIONAL_SHARED.contains(&name),
        "{name} is not optional shared data (only {OPTIONAL_SHARED:?}); \
         keep what tests need in data/samples"
    );
    let dir = workspace_root()
        .join("..")
        .join("shared")
        .join("data")
        .join(name);
    dir.is_dir().then_some(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kept_samples_are_there() {
        for name in [SUN3D_OFFICE_FRAGMENT, TUM_FR1_XYZ_10] {
            let dir = sample_dir(name);
            assert!(dir.join("README.md").is_file(), "{}", dir.display());
        }
        assert!(samples_root().join("README.md").is_file());
    }

    #[test]
    fn optional_data_is_an_option() {
        if let Some(dir) = optional_shared_dir(TUM_FR1_RPY) {
            assert!(dir.ends_with(TUM_FR1_RPY) && dir.is_dir());
        }
    }

    #[test]
    #[should_panic(expected = "not optional shared data")]
    fn only_the_listed_optional_data_is_looked_for() {
        let _ = optional_shared_dir(SUN3D_OFFICE_FRAGMENT);
    }
}
