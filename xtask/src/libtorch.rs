//! Finding or installing libtorch 2.13.0, and the environment that points `tch` at it.
//!
//! Order of preference:
//! 1. `LIBTORCH` set by the user: checked (version, libraries) and used as it is.
//! 2. The project cache, `$ANCHORREG_CACHE_DIR`, else `$XDG_CACHE_HOME/anchorreg`, else
//!    `$HOME/.cache/anchorreg` (an empty variable counts as unset): a Python virtual environment `torch-2.13.0/` holding the
//!    PyPI wheel `torch==2.13.0`, whose `torch/` directory is a complete libtorch (headers
//!    and shared libraries; the CUDA build runs on a CPU-only machine).
//!
//! The install goes into `torch-2.13.0.partial/` and is renamed only once verified, so an
//! interrupted install is never mistaken for a complete one.

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

/// The libtorch version `tch` 0.26 is built against.
pub const TORCH_VERSION: &str = "2.13.0";

/// Marker written inside the cache directory once the install is verified.
const COMPLETE_MARKER: &str = ".anchorreg-complete";

/// glibc allocator settings for processes that run libtorch (see [`Libtorch::env`]):
/// huge pages for large blocks, no mmap for blocks under 4 GiB, no trimming.
pub const GLIBC_TUNABLES: &str = "glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=4294967295:\
     glibc.malloc.trim_threshold=4294967295";

/// A usable libtorch installation.
pub struct Libtorch {
    /// The directory holding `include/` and `lib/`.
    pub root: PathBuf,
}

impl Libtorch {
    /// Returns a verified libtorch, installing it into the cache first if needed.
    pub fn ensure() -> Result<Self> {
        if let Some(user) = std::env::var_os("LIBTORCH") {
            let root = PathBuf::from(user);
            verify(&root).with_context(|| {
                format!(
                    "LIBTORCH={} is not a usable libtorch {TORCH_VERSION}; unset LIBTORCH to let \
                     `cargo xtask setup` install one into the cache",
                    root.display()
                )
            })?;
            return Ok(Self { root });
        }
        let venv = cache_dir()?.join(format!("torch-{TORCH_VERSION}"));
        let root = torch_dir_in_venv(&venv);
        if venv.join(COMPLETE_MARKER).is_file() && verify(&root).is_ok() {
            return Ok(Self { root });
        }
        install(&venv)?;
        Ok(Self {
            root: torch_dir_in_venv(&venv),
        })
    }

    /// Environment variables for a cargo or test process that builds or runs `tch` code.
    pub fn env(&self) -> Vec<(String, String)> {
        let lib = self.root.join("lib");
        let mut library_path = OsString::from(lib.as_os_str());
        if let Some(old) = std::env::var_os("LD_LIBRARY_PATH").filter(|v| !v.is_empty()) {
            library_path.push(":");
            library_path.push(old);
        }
        let mut env = vec![
            ("LIBTORCH".into(), self.root.display().to_string()),
            (
                "LD_LIBRARY_PATH".into(),
                library_path.to_string_lossy().into_owned(),
            ),
        ];
        // One libtorch (OpenMP) thread unless the user chose: on two cores shared with
        // rayon's kernels and other processes, OpenMP's barriers stall whenever one of its
        // threads is descheduled (a CPU-preset training step: 1.1 s with one thread, 5.0 s
        // with two, same loaded machine; docs/benchmarks.md).
        if std::env::var_os("OMP_NUM_THREADS").is_none_or(|v| v.is_empty()) {
            env.push(("OMP_NUM_THREADS".into(), "1".into()));
        }
        // glibc returns every freed block above 32 MB to the kernel and faults it in again,
        // page by page, on the next allocation; libtorch allocates and frees the 67 MB coarse
        // plans and their gradients dozens of times a step. Keeping freed memory and backing
        // it by huge pages took a 256 px training step from 17.0 s to 9.1 s
        // (docs/benchmarks.md, "Allocator settings").
        if std::env::var_os("GLIBC_TUNABLES").is_none_or(|v| v.is_empty()) {
            env.push(("GLIBC_TUNABLES".into(), GLIBC_TUNABLES.into()));
        }
        env
    }
}

fn cache_dir() -> Result<PathBuf> {
    cache_dir_from(
        std::env::var_os("ANCHORREG_CACHE_DIR"),
        std::env::var_os("XDG_CACHE_HOME"),
        std::env::var_os("HOME"),
    )
    .context("neither ANCHORREG_CACHE_DIR, XDG_CACHE_HOME nor HOME is set: set one")
}

/// The project cache from the values of `ANCHORREG_CACHE_DIR`, `XDG_CACHE_HOME` and `HOME`
/// (in that order of preference); an empty value counts as unset.
fn cache_dir_from(
    anchorreg: Option<OsString>,
    xdg: Option<OsString>,
    home: Option<OsString>,
) -> Option<PathBuf> {
    let set = |v: Option<OsString>| v.filter(|v| !v.is_empty()).map(PathBuf::from);
    set(anchorreg)
        .or_else(|| set(xdg).map(|dir| dir.join("anchorreg")))
        .or_else(|| set(home).map(|home| home.join(".cache").join("anchorreg")))
}

/// `torch/` inside a virtual environment: `lib/pythonX.Y/site-packages/torch`.
fn torch_dir_in_venv(venv: &Path) -> PathBuf {
    let lib = venv.join("lib");
    if let Ok(entries) = fs::read_dir(&lib) {
        for entry in entries.flatten() {
            let candidate = entry.path().join("site-packages").join("torch");
            if entry.file_name().to_string_lossy().starts_with("python") && candidate.is_dir() {
                return candidate;
            }
        }
    }
    lib.join("python3").join("site-packages").join("torch")
}

/// Checks headers, the CPU library and the version of a libtorch directory.
fn verify(root: &Path) -> Result<()> {
    let cpu_library = root.join("lib").join("libtorch_cpu.so");
    if !cpu_library.is_file() {
        bail!("{} is missing", cpu_library.display());
    }
    let header = root.join("include").join("torch").join("script.h");
    if !header.is_file() {
        bail!(
            "{} is missing (a libtorch without C++ headers)",
            header.display()
        );
    }
    let version = installed_version(root)
        .with_context(|| format!("cannot tell the libtorch version in {}", root.display()))?;
    if version != TORCH_VERSION {
        bail!(
            "libtorch in {} is version {version}, tch 0.26 needs {TORCH_VERSION}",
            root.display()
        );
    }
    Ok(())
}

/// The version of a libtorch directory: `build-version` (the libtorch archive) or
/// `version.py` (the Python wheel), without a local suffix such as `+cu130`.
fn installed_version(root: &Path) -> Result<String> {
    let build_version = root.join("build-version");
    let text = if build_version.is_file() {
        fs::read_to_string(&build_version)?
    } else {
        let version_py = fs::read_to_string(root.join("version.py"))?;
        version_py
            .lines()
            .find_map(|line| line.strip_prefix("__version__"))
            .map(|rest| {
                rest.trim_start_matches([' ', '=', ':'])
                    .trim_start_matches("str")
                    .to_string()
            })
            .context("no __version__ line in version.py")?
    };
    let clean = text.trim().trim_matches(['\'', '"', ' ']).to_string();
    Ok(clean.split('+').next().unwrap_or_default().to_string())
}

fn install(venv: &Path) -> Result<()> {
    let partial = PathBuf::from(format!("{}.partial", venv.display()));
    eprintln!(
        "Installing libtorch {TORCH_VERSION} (the PyPI wheel torch=={TORCH_VERSION}, about 5 GB, \
         about 4 minutes; once) into {}",
        venv.display()
    );
    let parent = venv.parent().context("cache directory has no parent")?;
    fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    if partial.exists() {
        fs::remove_dir_all(&partial)
            .with_context(|| format!("cannot remove the stale {}", partial.display()))?;
    }
    let python = find_python()?;
    run_install_step(
        Command::new(&python).args(["-m", "venv"]).arg(&partial),
        "create a virtual environment",
    )
    .context("is Python's venv module installed? (Debian: apt-get install python3-venv)")?;
    let venv_python = partial.join("bin").join("python");
    run_install_step(
        Command::new(&venv_python).args([
            "-m",
            "pip",
            "install",
            "--no-input",
            "--disable-pip-version-check",
            &format!("torch=={TORCH_VERSION}"),
        ]),
        "pip install torch",
    )
    .context(
        "the torch wheel could not be installed: check that PyPI is reachable and that the \
         disk holds about 6 GB free, then run `cargo xtask setup` again; or set LIBTORCH to \
         an existing libtorch 2.13.0",
    )?;
    verify(&torch_dir_in_venv(&partial))
        .context("the installed torch wheel is not a usable libtorch")?;
    fs::write(partial.join(COMPLETE_MARKER), TORCH_VERSION)?;
    if venv.exists() {
        fs::remove_dir_all(venv).with_context(|| format!("cannot replace {}", venv.display()))?;
    }
    fs::rename(&partial, venv)
        .with_context(|| format!("cannot move {} to {}", partial.display(), venv.display()))?;
    eprintln!("libtorch {TORCH_VERSION} installed");
    Ok(())
}

fn find_python() -> Result<PathBuf> {
    for candidate in ["python3", "python"] {
        let ok = Command::new(candidate)
            .args([
                "-c",
                "import sys, venv; sys.exit(0 if sys.version_info >= (3, 10) else 1)",
            ])
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if ok {
            return Ok(PathBuf::from(candidate));
        }
    }
    bail!(
        "installing libtorch needs Python 3.10 or newer with the venv module on PATH \
         (Debian: apt-get install python3 python3-venv); or set LIBTORCH to an existing \
         libtorch {TORCH_VERSION}"
    )
}

fn run_install_step(command: &mut Command, what: &str) -> Result<()> {
    let status = command
        .status()
        .with_context(|| format!("cannot start the step to {what}"))?;
    if !status.success() {
        bail!("the step to {what} failed ({status})");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn some(s: &str) -> Option<OsString> {
        Some(OsString::from(s))
    }

    #[test]
    fn the_cache_dir_prefers_anchorreg_then_xdg_then_home() {
        assert_eq!(
            cache_dir_from(some("/c"), some("/x"), some("/h")),
            Some(PathBuf::from("/c"))
        );
        assert_eq!(
            cache_dir_from(None, some("/x"), some("/h")),
            Some(PathBuf::from("/x/anchorreg"))
        );
        assert_eq!(
            cache_dir_from(None, None, some("/h")),
            Some(PathBuf::from("/h/.cache/anchorreg"))
        );
        assert_eq!(cache_dir_from(None, None, None), None);
    }

    #[test]
    fn empty_values_count_as_unset() {
        assert_eq!(
            cache_dir_from(some(""), some("/x"), some("/h")),
            Some(PathBuf::from("/x/anchorreg"))
        );
        assert_eq!(
            cache_dir_from(some(""), some(""), some("/h")),
            Some(PathBuf::from("/h/.cache/anchorreg"))
        );
        assert_eq!(cache_dir_from(some(""), some(""), some("")), None);
    }
}
