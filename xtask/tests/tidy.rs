//! Tidy checks over the whole repository: crate hygiene the compiler does not enforce.

use std::fs;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn member_manifests() -> Vec<PathBuf> {
    let mut manifests = vec![
        root().join("xtask/Cargo.toml"),
        root().join("tests/Cargo.toml"),
    ];
    for entry in fs::read_dir(root().join("crates")).unwrap() {
        let manifest = entry.unwrap().path().join("Cargo.toml");
        if manifest.is_file() {
            manifests.push(manifest);
        }
    }
    manifests
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name == "target" || name == "fuzz" {
            continue;
        }
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn every_member_inherits_the_workspace_lints() {
    for manifest in member_manifests() {
        let text = fs::read_to_string(&manifest).unwrap();
        assert!(
            text.contains("[lints]\nworkspace = true"),
            "{} does not inherit [workspace.lints]",
            manifest.display()
        );
    }
}

#[test]
fn math_and_data_crates_never_depend_on_tch() {
    for krate in ["geometry", "matching", "rgbd"] {
        let manifest = root().join("crates").join(krate).join("Cargo.toml");
        let text = fs::read_to_string(&manifest).unwrap();
        let depends_on_tch = text.lines().any(|line| {
            let key = line.split(['=', '.']).next().unwrap_or("").trim();
            key == "tch" || key == "anchorreg-network"
        });
        assert!(!depends_on_tch, "{} depends on tch", manifest.display());
    }
}

#[test]
fn every_crate_root_and_module_has_module_docs() {
    let mut files = Vec::new();
    rust_files(&root().join("crates"), &mut files);
    rust_files(&root().join("xtask"), &mut files);
    rust_files(&root().join("tests"), &mut files);
    assert!(!files.is_empty());
    for file in files {
        let text = fs::read_to_string(&file).unwrap();
        let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        // Bodies pulled in with `include!` cannot carry inner docs; they say so in a comment.
        let included_body = file.to_string_lossy().ends_with("_body.rs") && first.starts_with("//");
        assert!(
            first.starts_with("//!") || first.starts_with("#![") || included_body,
            "{} does not start with a //! module doc",
            file.display()
        );
    }
}

#[test]
fn ci_runs_the_readme_test_command() {
    let ci = fs::read_to_string(root().join(".ci/run")).unwrap();
    let readme = fs::read_to_string(root().join("README.md")).unwrap();
    assert!(
        ci.contains("cargo xtask test"),
        ".ci/run must call `cargo xtask test`"
    );
    assert!(
        readme.contains("cargo xtask test"),
        "README must show `cargo xtask test`"
    );
}

#[test]
fn the_documents_every_engineer_updates_exist() {
    for doc in [
        "docs/architecture.md",
        "docs/benchmarks.md",
        "docs/method.md",
        "README.md",
    ] {
        let text = fs::read_to_string(root().join(doc)).unwrap_or_default();
        assert!(text.len() > 200, "{doc} is missing or nearly empty");
    }
}

/// The only files that may name data outside the repository (`../shared/data`): the
/// helper that resolves optional larger data and skips cleanly without it, and the
/// renderer's refusal to take real evaluation frames as textures.
const OPTIONAL_DATA_PATH_FILES: &[&str] =
    &["crates/rgbd/src/samples.rs", "crates/cli/src/render.rs"];

fn tracked_text_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name == "target" || name.starts_with('.') || name == "samples" || name == "out" {
            continue;
        }
        if path.is_dir() {
            tracked_text_files(&path, out);
        } else if ["rs", "toml", "sh", "py", "md"]
            .iter()
            .any(|e| path.extension().is_some_and(|x| x == *e))
        {
            out.push(path);
        }
    }
}

#[test]
fn nothing_but_the_optional_steps_reads_data_outside_the_repository() {
    let root = root();
    let mut files = Vec::new();
    for dir in [
        "crates",
        "xtask",
        "tests",
        "data-scripts",
        "docs",
        "configs",
    ] {
        tracked_text_files(&root.join(dir), &mut files);
    }
    files.push(root.join("README.md"));
    let this_file = root.join("xtask/tests/tidy.rs");
    let mut offenders = Vec::new();
    for file in files {
        let relative = file
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        if file == this_file || OPTIONAL_DATA_PATH_FILES.contains(&relative.as_str()) {
            continue;
        }
        let text = fs::read_to_string(&file).unwrap_or_default();
        for (k, line) in text.lines().enumerate() {
            if line.contains("../shared") || line.contains("shared/data") {
                offenders.push(format!("{relative}:{}: {}", k + 1, line.trim()));
            }
        }
    }
    assert!(
        offenders.is_empty(),
        "data paths outside the repository (use anchorreg_rgbd::samples, or add an optional \
         step to OPTIONAL_DATA_PATH_FILES):\n{}",
        offenders.join("\n")
    );
}
