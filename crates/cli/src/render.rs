//! `anchorreg render`: renders synthetic indoor RGB-D sequences in the 3DMatch layout.
//!
//! ```text
//! anchorreg render --scenes N --frames M --out DIR [--size S|WxH] [--seed K]
//!                  [--textures DIR] [--no-noise]
//! ```
//!
//! Scene `i` goes to `DIR/scene-XXXX/` (one sequence directory each, with its
//! `camera-intrinsics.txt`), and `DIR/manifest.json` lists the scene seeds, frame
//! counts, image size and sensor settings. The output is byte-identical for a seed.

use std::path::PathBuf;
use std::time::Instant;

use anchorreg_rgbd::render::{
    PhotoLibrary, RenderSettings, SequenceConfig, SyntheticSequence, scene_seed,
};
use anchorreg_rgbd::writer::{RenderManifest, SceneEntry, SequenceWriter};
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

/// Renders synthetic RGB-D scenes with exact poses in the 3DMatch/SUN3D layout.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of scenes (one sequence directory each).
    #[arg(long)]
    scenes: usize,
    /// Frames per scene (30 fps handheld trajectory).
    #[arg(long)]
    frames: usize,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Image size: `S` for S x S, or `WxH`. The field of view is a Kinect's
    /// (fx = 525 W / 640, fy = 525 H / 480).
    #[arg(long, default_value = "256", value_parser = parse_size)]
    size: (u32, u32),
    /// Seed of the whole set; scene `i`'s seed derives from it.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder of photographs (.png/.jpg) to crop part of the textures from.
    #[arg(long)]
    textures: Option<PathBuf>,
    /// Switch the sensor model off: exact depth, no holes, no colour noise.
    #[arg(long)]
    no_noise: bool,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let parse = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|e| format!("bad size {s:?}: {e}"))
            .and_then(|n| {
                if (8..=4096).contains(&n) {
                    Ok(n)
                } else {
                    Err(format!("size {n} is outside 8..=4096"))
                }
            })
    };
    match s.split_once(['x', 'X']) {
        Some((w, h)) => Ok((parse(w)?, parse(h)?)),
        None => {
            let n = parse(s)?;
            Ok((n, n))
        }
    }
}

/// Whether `dir` lies inside the real evaluation frames: the repository's samples
/// (`data/samples`) or a `shared/data` directory beside the checkout.
fn is_shared_test_data(dir: &std::path::Path) -> bool {
    let path = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let parts: Vec<_> = path
        .components()
        .map(|c| c.as_os_str().to_owned())
        .collect();
    let samples = anchorreg_rgbd::samples::samples_root();
    let samples = samples.canonicalize().unwrap_or(samples);
    path.starts_with(&samples)
        || parts
            .windows(2)
            .any(|w| (w[0] == "shared" && w[1] == "data") || (w[0] == "data" && w[1] == "samples"))
}

pub fn run(args: Args) -> Result<()> {
    if args.scenes == 0 || args.frames == 0 {
        bail!("--scenes and --frames must be positive");
    }
    let photos = match &args.textures {
        Some(dir) if is_shared_test_data(dir) => {
            bail!(
                "--textures {} points into the shared test data; real test frames must not \
                 become training textures",
                dir.display()
            )
        }
        Some(dir) => Some(
            PhotoLibrary::load(dir)
                .with_context(|| format!("loading textures from {}", dir.display()))?,
        ),
        None => None,
    };
    let mut settings = RenderSettings::kinect(args.size.0, args.size.1)?;
    if args.no_noise {
        settings = settings.without_noise();
    }
    let config = SequenceConfig::for_image(args.size.0, args.size.1);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    let total = (args.scenes * args.frames) as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta}) {msg}",
        )?
        .progress_chars("=> "),
    );
    let mut manifest = RenderManifest {
        generator: format!("anchorreg-render {}", env!("CARGO_PKG_VERSION")),
        seed: args.seed,
        width: args.size.0,
        height: args.size.1,
        camera: settings.camera,
        noise: settings.noise,
        depth_range: [settings.min_depth, settings.max_depth],
        fps: config.trajectory.fps,
        textures: args.textures.as_ref().map(|p| p.display().to_string()),
        scenes: Vec::with_capacity(args.scenes),
    };
    let start = Instant::now();
    for i in 0..args.scenes {
        let name = format!("scene-{i:04}");
        bar.set_message(name.clone());
        let seed = scene_seed(args.seed, i as u64);
        let seq =
            SyntheticSequence::generate(seed, args.frames, &settings, &config, photos.as_ref())
                .with_context(|| format!("generating {name}"))?;
        let writer = SequenceWriter::create(&args.out.join(&name), &settings.camera)?;
        // Frames are independent given the sequence: render and encode them in parallel.
        (0..args.frames)
            .into_par_iter()
            .try_for_each(|k| -> Result<()> {
                let frame = seq
                    .frame(k)
                    .with_context(|| format!("rendering {name} frame {k}"))?;
                writer.write_frame(k, &frame)?;
                bar.inc(1);
                Ok(())
            })?;
        manifest.scenes.push(SceneEntry {
            name,
            seed,
            frames: args.frames,
        });
        // Rewritten after every scene, so an interrupted run still lists what is done.
        manifest.write(&args.out)?;
    }
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} scenes x {} frames ({}x{}) to {} in {:.1} s ({:.0} frames/s)",
        args.scenes,
        args.frames,
        args.size.0,
        args.size.1,
        args.out.display(),
        secs,
        total as f64 / secs
    );
    Ok(())
}
