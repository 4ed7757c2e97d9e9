//! Checks the subcommands make before any work, so that a bad input fails at once and
//! leaves nothing behind: every output path can be written where it was asked for (its
//! directory exists and is a directory; a file is not an existing directory), and a frame
//! is large enough for the network and has depth within the maximum depth. Each error
//! names the flag, the path or the value.

use std::path::Path;

use anchorreg::RegisterError;
use anchorreg::registrar::MIN_IMAGE_SIDE;
use anchorreg_rgbd::{RgbdError, RgbdFrame};
use anyhow::{Result, bail};

/// The nearest ancestor of `path` (itself included) that exists.
fn existing_ancestor(path: &Path) -> Option<&Path> {
    path.ancestors()
        .find(|p| !p.as_os_str().is_empty() && p.exists())
}

/// `path`'s directory (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Checks that the file `path` given to `flag` can be written: it is not a directory, and
/// its directory exists (outputs are written atomically into it; it is not created).
pub fn check_output_file(flag: &str, path: &Path) -> Result<()> {
    if path.is_dir() {
        bail!(
            "{flag} {}: cannot write the file, it is a directory",
            path.display()
        );
    }
    let dir = parent_dir(path);
    if dir.is_dir() {
        return Ok(());
    }
    match existing_ancestor(dir) {
        Some(a) if !a.is_dir() => bail!(
            "{flag} {}: cannot write the file, {} is not a directory",
            path.display(),
            a.display()
        ),
        _ => bail!(
            "{flag} {}: cannot write the file, its directory {} does not exist",
            path.display(),
            dir.display()
        ),
    }
}

/// Checks that the directory `dir` given to `flag` exists as a directory or can be
/// created (its nearest existing ancestor is a directory). Nothing is created.
pub fn check_output_dir(flag: &str, dir: &Path) -> Result<()> {
    match existing_ancestor(dir) {
        Some(a) if !a.is_dir() => {
            if a == dir {
                bail!("{flag} {}: not a directory", dir.display());
            }
            bail!(
                "{flag} {}: cannot create the directory, {} is not a directory",
                dir.display(),
                a.display()
            )
        }
        _ => Ok(()),
    }
}

/// Nearest depth (metres) the registration reads; closer depth is invalid (the test-time
/// path's preprocessing range starts here).
const MIN_DEPTH: f32 = 1e-3;

/// Checks a loaded frame against what the registration needs, naming its files: both
/// image sides at least [`MIN_IMAGE_SIDE`] pixels (`color` names the frame), some valid
/// depth ([`RgbdError::EmptyDepth`] naming `depth`), and some of it within `max_depth`
/// metres.
pub fn check_frame(
    frame: &RgbdFrame,
    color: &Path,
    depth: &Path,
    max_depth: f32,
) -> Result<(), RegisterError> {
    let (w, h) = (frame.camera.width, frame.camera.height);
    if w.min(h) < MIN_IMAGE_SIDE {
        return Err(RegisterError::Data {
            reason: format!(
                "{} is {w}x{h} pixels; the network needs images of at least \
                 {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE}",
                color.display()
            ),
        });
    }
    let valid = frame
        .depth
        .iter()
        .copied()
        .filter(|z| z.is_finite() && *z > 0.0);
    let Some((near, far)) = valid.fold(None, |range: Option<(f32, f32)>, z| {
        Some(range.map_or((z, z), |(a, b)| (a.min(z), b.max(z))))
    }) else {
        return Err(RgbdError::EmptyDepth {
            path: depth.to_path_buf(),
        }
        .into());
    };
    if !frame
        .depth
        .iter()
        .any(|&z| (MIN_DEPTH..=max_depth).contains(&z))
    {
        return Err(RegisterError::Data {
            reason: format!(
                "{}: no valid depth within --max-depth {max_depth} m (its depth lies in \
                 {near:.3}..{far:.3} m)",
                depth.display()
            ),
        });
    }
    Ok(())
}

/// Checks the frame size of a dataset's frames before any is loaded: every frame of a
/// sequence has its camera's size, so the first frame's colour file is named.
pub fn check_sequence_size(sequence: &anchorreg_rgbd::loaders::Sequence) -> Result<()> {
    let c = sequence.camera();
    if c.width.min(c.height) < MIN_IMAGE_SIDE {
        let first = sequence
            .entries()
            .first()
            .map(|e| e.color_path.display().to_string())
            .unwrap_or_else(|| sequence.root().display().to_string());
        bail!(
            "{first} (and every frame of {}) is {}x{} pixels; the network needs images of \
             at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE}",
            sequence.root().display(),
            c.width,
            c.height
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_under_a_file_or_in_a_missing_directory_are_refused() {
        let dir =
            std::env::temp_dir().join(format!("anchorreg-cli-outputs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("afile");
        std::fs::write(&file, "x").unwrap();
        check_output_file("--out", &dir.join("report.json")).unwrap();
        check_output_file("--out", Path::new("report.json")).unwrap();
        let e = check_output_file("--out", &file.join("report.json")).unwrap_err();
        assert!(e.to_string().contains("afile is not a directory"), "{e}");
        let e = check_output_file("--ply", &dir.join("no").join("a.ply")).unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        let e = check_output_file("--out", &dir).unwrap_err();
        assert!(e.to_string().contains("it is a directory"), "{e}");
        check_output_dir("--out", &dir.join("new").join("deeper")).unwrap();
        let e = check_output_dir("--out", &file.join("run")).unwrap_err();
        assert!(e.to_string().contains("afile is not a directory"), "{e}");
        let e = check_output_dir("--out", &file).unwrap_err();
        assert!(e.to_string().contains("not a directory"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
