//! Shared pieces of the bad-input matrix (`bad_input_*` modules): one rendered scene per
//! test binary (frame files, a 3DMatch-layout sequence, an intrinsics file), a fresh
//! directory per case, ways to break a file, checkpoints to break, and the assertions
//! every case makes: exit code 1, the reason on stderr, no output and no temporary file
//! left behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use anchorreg_geometry::PinholeCamera;
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
use anchorreg_rgbd::writer::{SequenceWriter, encode_color_png, encode_depth_png, intrinsics_text};

/// Side of the rendered frames (pixels).
pub const SIDE: u32 = 96;
/// Frames of the rendered sequence.
pub const FRAMES: usize = 5;
/// Rendered frames between two written ones.
const GAP: usize = 8;
/// The network input size the cases use (`--size`), small to keep them fast.
pub const SIZE: &str = "64";

/// The files every case starts from.
pub struct Fixture {
    /// The test binary's scratch directory (cases live under it).
    pub root: PathBuf,
    /// The frames written, in order.
    pub frames: Vec<RgbdFrame>,
    /// Their camera.
    pub camera: PinholeCamera,
    /// The 3DMatch-layout sequence of `frames`.
    pub sequence: PathBuf,
    /// `frames[0]` as colour and depth PNGs.
    pub source: [PathBuf; 2],
    /// `frames[1]` as colour and depth PNGs.
    pub target: [PathBuf; 2],
    /// JSON intrinsics of both (with their size).
    pub intrinsics: PathBuf,
}

/// Removes the scratch directories of earlier runs whose process has gone.
fn remove_stale(parent: &Path) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(pid) = name.strip_prefix("bad-input-")
            && pid.parse::<u32>().is_ok()
            && !Path::new("/proc").join(pid).exists()
        {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// The rendered fixture, made once per test binary.
pub fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        // One folder per process under cargo's scratch directory, so that concurrent runs
        // do not clobber each other; the folders of finished runs are removed.
        let parent = Path::new(env!("CARGO_TARGET_TMPDIR"));
        remove_stale(parent);
        let root = parent.join(format!("bad-input-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let dir = root.join("fixture");
        std::fs::create_dir_all(&dir).unwrap();
        let settings = RenderSettings::square(SIDE).unwrap();
        let scene = SyntheticSequence::generate(
            33,
            (FRAMES - 1) * GAP + 1,
            &settings,
            &SequenceConfig::for_image(SIDE, SIDE),
            None,
        )
        .unwrap();
        let frames: Vec<RgbdFrame> = (0..FRAMES).map(|k| scene.frame(k * GAP).unwrap()).collect();
        let sequence = dir.join("sequence");
        let writer = SequenceWriter::create(&sequence, &settings.camera).unwrap();
        for (k, frame) in frames.iter().enumerate() {
            writer.write_frame(k, frame).unwrap();
        }
        let write = |frame: &RgbdFrame, stem: &str| {
            let color = dir.join(format!("{stem}-color.png"));
            let depth = dir.join(format!("{stem}-depth.png"));
            write_color(&color, &frame.color, SIDE, SIDE);
            write_depth(&depth, &frame.depth, SIDE, SIDE);
            [color, depth]
        };
        let source = write(&frames[0], "source");
        let target = write(&frames[1], "target");
        let c = settings.camera;
        let intrinsics = dir.join("camera.json");
        std::fs::write(
            &intrinsics,
            format!(
                r#"{{"fx": {}, "fy": {}, "cx": {}, "cy": {}, "width": {}, "height": {}}}"#,
                c.fx, c.fy, c.cx, c.cy, c.width, c.height
            ),
        )
        .unwrap();
        Fixture {
            root,
            frames,
            camera: c,
            sequence,
            source,
            target,
            intrinsics,
        }
    })
}

/// A fresh, empty directory for one case of one module.
pub fn case_dir(module: &str, case: &str) -> PathBuf {
    let dir = fixture().root.join(module).join(case);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A path as a command-line argument.
pub fn arg(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// Command-line arguments from string slices.
pub fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// Sets `flag`'s value in `args`, or appends the flag and the value.
pub fn set(args: &mut Vec<String>, flag: &str, value: impl Into<String>) {
    let value = value.into();
    match args.iter().position(|a| a == flag) {
        Some(k) => args[k + 1] = value,
        None => args.extend([flag.to_string(), value]),
    }
}

/// Runs `anchorreg SUBCOMMAND ARGS...`.
pub fn anchorreg(subcommand: &str, args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_anchorreg"))
        .arg(subcommand)
        .args(args)
        .env("NO_COLOR", "1")
        // The messages as a user sees them, without anyhow's backtrace.
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .unwrap()
}

/// Writes 8-bit RGB as a PNG.
pub fn write_color(path: &Path, rgb: &[u8], width: u32, height: u32) {
    std::fs::write(path, encode_color_png(path, rgb, width, height).unwrap()).unwrap();
}

/// Writes metric depth as a 16-bit millimetre PNG.
pub fn write_depth(path: &Path, depth: &[f32], width: u32, height: u32) {
    std::fs::write(path, encode_depth_png(path, depth, width, height).unwrap()).unwrap();
}

/// Writes an 8-bit single-channel PNG (what a depth file must not be).
pub fn write_depth_8bit(path: &Path, width: u32, height: u32) {
    image::GrayImage::from_pixel(width, height, image::Luma([40]))
        .save(path)
        .unwrap();
}

/// Writes a 16-bit RGB PNG (what a colour file must not be).
pub fn write_color_16bit(path: &Path, width: u32, height: u32) {
    image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_pixel(
        width,
        height,
        image::Rgb([1000, 2000, 3000]),
    )
    .save(path)
    .unwrap();
}

/// Writes the top-left `width x height` corner of frame `k` as colour and depth PNGs.
pub fn write_crop(k: usize, color: &Path, depth: &Path, width: u32, height: u32) {
    let frame = &fixture().frames[k];
    let (w, h) = (width as usize, height as usize);
    let side = SIDE as usize;
    let rgb: Vec<u8> = (0..h)
        .flat_map(|v| frame.color[3 * v * side..3 * (v * side + w)].to_vec())
        .collect();
    let z: Vec<f32> = (0..h)
        .flat_map(|v| frame.depth[v * side..v * side + w].to_vec())
        .collect();
    write_color(color, &rgb, width, height);
    write_depth(depth, &z, width, height);
}

/// Cuts a file down to its first 40 % (a download that stopped).
pub fn truncate(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    std::fs::write(path, &bytes[..bytes.len() * 2 / 5]).unwrap();
}

/// Replaces a file by text that is no image.
pub fn not_an_image(path: &Path) {
    std::fs::write(path, "this is a text file, not an image\n").unwrap();
}

/// A copy of the fixture's sequence in `dir/sequence`.
pub fn copy_sequence(dir: &Path) -> PathBuf {
    let to = dir.join("sequence");
    std::fs::create_dir_all(&to).unwrap();
    for entry in std::fs::read_dir(&fixture().sequence).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
    to
}

/// A file name of frame `k` of a 3DMatch-layout sequence: `frame-00000K.KIND`.
pub fn frame_file(k: usize, kind: &str) -> String {
    format!("frame-{k:06}.{kind}")
}

/// Replaces every frame of a copied sequence by its `side x side` top-left corner and
/// its intrinsics by a camera of that size.
pub fn shrink_sequence(sequence: &Path, side: u32) {
    for k in 0..FRAMES {
        write_crop(
            k,
            &sequence.join(frame_file(k, "color.png")),
            &sequence.join(frame_file(k, "depth.png")),
            side,
            side,
        );
    }
    let c = fixture().camera;
    let small = PinholeCamera::new(
        c.fx,
        c.fy,
        f64::from(side) / 2.0,
        f64::from(side) / 2.0,
        side,
        side,
    )
    .unwrap();
    std::fs::write(
        sequence.join("camera-intrinsics.txt"),
        intrinsics_text(&small),
    )
    .unwrap();
}

/// Writes a 3x3 K `camera-intrinsics.txt` of the fixture's camera with `fx`, `cx`
/// replaced where given (text, so that `nan` can be written).
pub fn write_k(path: &Path, fx: &str, cx: &str) {
    let c = fixture().camera;
    std::fs::write(path, format!("{fx} 0 {cx}\n0 {} {}\n0 0 1\n", c.fy, c.cy)).unwrap();
}

/// The repository's default model directory.
pub fn default_model_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default")
}

/// A copy of the default model's two files in `dir`; returns the `.safetensors` path.
pub fn copy_default_model(dir: &Path) -> PathBuf {
    for name in ["network.safetensors", "network.json"] {
        std::fs::copy(default_model_dir().join(name), dir.join(name)).unwrap();
    }
    dir.join("network.safetensors")
}

/// The variable a NaN checkpoint spoils.
pub const NAN_TENSOR: &str = "backbone.conv1.weight";

/// The default model with one weight of [`NAN_TENSOR`] set to NaN, written once per test
/// binary (`nan-model/network.safetensors`).
pub fn nan_checkpoint() -> &'static Path {
    static NAN: OnceLock<PathBuf> = OnceLock::new();
    NAN.get_or_init(|| {
        let dir = fixture().root.join("nan-model");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("network.safetensors");
        let original = copy_default_model(&dir);
        // Edit the stored bytes: the first element of the tensor becomes a quiet NaN.
        let mut bytes = std::fs::read(&original).unwrap();
        let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + header_len]).unwrap();
        let entry = &header[NAN_TENSOR];
        assert_eq!(entry["dtype"], "F32", "{entry}");
        let start = 8 + header_len + entry["data_offsets"][0].as_u64().unwrap() as usize;
        bytes[start..start + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        std::fs::write(&path, bytes).unwrap();
        path
    })
}

/// Breaks an input in a case's directory and returns the command's arguments.
pub type Setup = dyn Fn(&Path) -> Vec<String> + Send + Sync;

/// One bad input: its name, the arguments that carry it (made in the case's directory)
/// and what stderr must contain.
pub struct Case {
    /// Names the case in failures (and its directory).
    pub name: &'static str,
    /// Breaks the input in the case's directory and returns the command's arguments.
    pub setup: Box<Setup>,
    /// Substrings stderr must contain: the file or value, and the reason.
    pub expected: Vec<String>,
}

impl Case {
    /// A case.
    pub fn new(
        name: &'static str,
        expected: &[&str],
        setup: impl Fn(&Path) -> Vec<String> + Send + Sync + 'static,
    ) -> Self {
        Self {
            name,
            setup: Box::new(setup),
            expected: expected.iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// Every file a command could leave in `dir` (recursively) as names relative to it.
fn leftovers(dir: &Path) -> Vec<String> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p.clone());
            }
            found.push(
                p.strip_prefix(dir)
                    .unwrap_or(&p)
                    .to_string_lossy()
                    .into_owned(),
            );
        }
    }
    found.sort();
    found
}

/// Whether a file name is a temporary of an atomic write (`.NAME.<pid>.tmp[.ext]`).
fn is_temporary(name: &str) -> bool {
    let base = name.rsplit('/').next().unwrap_or(name);
    base.starts_with('.') && (base.ends_with(".tmp") || base.contains(".tmp."))
}

/// Runs every case of a module: `anchorreg SUBCOMMAND` with the case's arguments must exit
/// with 1, print every expected substring, leave `dir/out` (the outputs' directory, made
/// empty before the run) empty and leave no temporary file anywhere in the case's
/// directory. Failures are collected and reported together.
pub fn run_cases(module: &str, subcommand: &str, cases: &[Case]) {
    let mut failures = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for case in cases {
        assert!(seen.insert(case.name), "two cases named {}", case.name);
        let dir = case_dir(module, case.name);
        let out_dir = dir.join("out");
        std::fs::create_dir_all(&out_dir).unwrap();
        let args = (case.setup)(&dir);
        let output = anchorreg(subcommand, &args);
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        let mut wrong = Vec::new();
        if output.status.code() != Some(1) {
            wrong.push(format!("exit code {:?}, expected 1", output.status.code()));
        }
        for e in &case.expected {
            if !stderr.contains(e.as_str()) {
                wrong.push(format!("stderr lacks {e:?}"));
            }
        }
        let written = leftovers(&out_dir);
        if !written.is_empty() {
            wrong.push(format!("outputs left in out/: {written:?}"));
        }
        let temporaries: Vec<String> = leftovers(&dir)
            .into_iter()
            .filter(|n| is_temporary(n))
            .collect();
        if !temporaries.is_empty() {
            wrong.push(format!("temporary files left: {temporaries:?}"));
        }
        // The message in one line, for docs/bad-input.md (`--nocapture`).
        let key: Vec<&str> = stderr
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && *l != "Caused by:")
            .collect();
        eprintln!(
            "CASE {module}/{}: exit {:?}: {}",
            case.name,
            output.status.code(),
            key.join(" | ")
        );
        if !wrong.is_empty() {
            failures.push(format!(
                "{}: {}\n  args: {args:?}\n  stderr: {stderr}",
                case.name,
                wrong.join("; ")
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases of {module} failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

/// A regular file at `dir/afile`, so that `dir/afile/NAME` cannot be written (tests run
/// as root, so permissions would not stop a write).
pub fn unwritable(dir: &Path, name: &str) -> String {
    let file = dir.join("afile");
    std::fs::write(&file, "a file, not a directory\n").unwrap();
    arg(&file.join(name))
}

/// Breaks a copy of the rendered sequence in a case's directory and returns the command's
/// arguments (each dataset module's `broken`).
pub type BreakSequence = fn(&Path, &dyn Fn(&Path)) -> Vec<String>;

/// The sequence's intrinsics file.
pub fn k_file(sequence: &Path) -> PathBuf {
    sequence.join("camera-intrinsics.txt")
}

/// The intrinsics cases every dataset entry point shares: NaN, zero and negative focal
/// lengths, and a principal point `cx = outside_cx` outside the 96x96 images.
pub fn intrinsics_cases(broken: BreakSequence, outside_cx: &'static str) -> Vec<Case> {
    let pp = format!("cx={outside_cx}");
    vec![
        Case::new(
            "intrinsics_nan",
            &["camera-intrinsics.txt", "non-finite"],
            move |d| broken(d, &|s| write_k(&k_file(s), "nan", "48")),
        ),
        Case::new(
            "intrinsics_zero_focal",
            &["camera-intrinsics.txt", "fx=0"],
            move |d| broken(d, &|s| write_k(&k_file(s), "0", "48")),
        ),
        Case::new(
            "intrinsics_negative_focal",
            &["camera-intrinsics.txt", "fx=-80"],
            move |d| broken(d, &|s| write_k(&k_file(s), "-80", "48")),
        ),
        Case::new(
            "principal_point_outside",
            &["camera-intrinsics.txt", &pp, "96x96"],
            move |d| broken(d, &|s| write_k(&k_file(s), "80", outside_cx)),
        ),
    ]
}
