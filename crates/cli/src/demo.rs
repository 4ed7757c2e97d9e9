//! `anchorreg demo`: the README's main job. Renders a small synthetic scene (once), registers
//! its pairs with the embedded default model (the paper's test-time path), beside the
//! SyncMatch baseline (the committed `models/syncmatch/` checkpoint, by its training-time
//! path) and the identity pose, prints the registration table, and writes the aligned
//! clouds of one pair as a PLY and its correspondences as a PNG.
//!
//! ```text
//! anchorreg demo [--out out/demo] [--frames 61] [--gap 10] [--seed 2026]
//!                [--syncmatch models/syncmatch] [--device auto|cpu|cuda[:N]]
//! ```

use std::path::PathBuf;
use std::time::Instant;

use anchorreg::default_model;
use anchorreg::export::{matches, ply};
use anchorreg::registrar::RegistrarConfig;
use anchorreg_rgbd::loaders::threedmatch;
use anchorreg_rgbd::sampling::urr_test_pairs;
use anchorreg_rgbd::writer::write_atomic;
use anchorreg_trainer::ablate::ensure_rendered;
use anchorreg_trainer::eval::{
    EvalSummary, Method, PairRecord, evaluate_pair, load_model, markdown_tables, summarize_records,
};
use anyhow::{Context, Result, bail};

/// Renders a scene, registers its pairs and writes what came out.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output directory (the rendered scene, the tables, the PLY and the PNG).
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Frames of the rendered scene (30 fps hand-held trajectory).
    #[arg(long, default_value_t = 61)]
    frames: usize,
    /// Frames between the two frames of a pair (pairs frames[::gap]).
    #[arg(long, default_value_t = 10)]
    gap: usize,
    /// Seed of the scene (the default model's training scenes use seed 0).
    #[arg(long, default_value_t = 2026)]
    seed: u64,
    /// The SyncMatch model directory (`cargo xtask ablate --export syncm=DIR` writes one).
    #[arg(long, default_value = "models/syncmatch")]
    syncmatch: PathBuf,
    /// Where the network runs: `auto` (CUDA device 0 when libtorch sees one), `cpu`,
    /// `cuda` or `cuda:N`.
    #[arg(long, default_value = "auto")]
    device: anchorreg_network::DevicePreference,
}

pub fn run(args: Args) -> Result<()> {
    let total = Instant::now();
    let scene_dir = args.out.join("scene");
    let clock = Instant::now();
    ensure_rendered(&scene_dir, args.seed, 1, args.frames, 256)
        .with_context(|| format!("rendering the demo scene into {}", scene_dir.display()))?;
    let sequence = threedmatch::open(&scene_dir.join("scene-0000"))?;
    let pairs = urr_test_pairs(sequence.len(), args.gap)?;
    if pairs.is_empty() {
        bail!("{} frames give no pair at gap {}", args.frames, args.gap);
    }
    println!(
        "scene: {} ({} frames, 256x256, seed {}), {} pairs frames[::{}] ({:.1} s)",
        scene_dir.display(),
        sequence.len(),
        args.seed,
        pairs.len(),
        args.gap,
        clock.elapsed().as_secs_f64()
    );

    let device = crate::device::resolve(args.device)?;
    let clock = Instant::now();
    let registrar = default_model::registrar_on(RegistrarConfig::default(), device)?;
    let syncmatch = if args.syncmatch.join("network.safetensors").is_file() {
        Some(
            load_model(&args.syncmatch, device)
                .with_context(|| format!("loading {}", args.syncmatch.display()))?,
        )
    } else {
        eprintln!(
            "note: {} is missing; the SyncMatch row is left out",
            args.syncmatch.display()
        );
        None
    };
    println!(
        "models: default (embedded), SyncMatch {} ({:.1} s)",
        syncmatch.as_ref().map_or("-".to_string(), |m| format!(
            "{} ({})",
            args.syncmatch.display(),
            anchorreg_trainer::baselines::method_name(m.config.method)
        )),
        clock.elapsed().as_secs_f64()
    );

    let ours_method = Method::Registrar(&registrar);
    let sync_method = syncmatch.as_ref().map(|m| Method::Training {
        net: &m.net,
        config: &m.config,
    });
    let mut ours: Vec<PairRecord> = Vec::new();
    let mut sync: Vec<PairRecord> = Vec::new();
    let mut identity: Vec<PairRecord> = Vec::new();
    let mut loaded = Vec::new();
    println!(
        "\n| pair | ours R (deg) | ours t (cm) | ours conf | SyncMatch R | SyncMatch t | \
         identity R | identity t |\n|---|---|---|---|---|---|---|---|"
    );
    for &(i, j) in &pairs {
        let pair = sequence.load_pair(i, j)?;
        let o = evaluate_pair(&ours_method, &pair.source, &pair.target, i, j)?;
        let s = match &sync_method {
            Some(m) => Some(evaluate_pair(m, &pair.source, &pair.target, i, j)?),
            None => None,
        };
        let id = evaluate_pair(&Method::Identity, &pair.source, &pair.target, i, j)?;
        let cell = |r: &Option<PairRecord>, rot: bool| {
            r.as_ref().map_or("-".to_string(), |r| {
                format!(
                    "{:.2}",
                    if rot {
                        r.error.rotation_deg
                    } else {
                        r.error.translation_cm
                    }
                )
            })
        };
        println!(
            "| {i}-{j} | {:.2} | {:.2} | {:.2} | {} | {} | {:.2} | {:.2} |",
            o.error.rotation_deg,
            o.error.translation_cm,
            o.confidence,
            cell(&s, true),
            cell(&s, false),
            id.error.rotation_deg,
            id.error.translation_cm
        );
        ours.push(o);
        if let Some(s) = s {
            sync.push(s);
        }
        identity.push(id);
        loaded.push(pair);
    }
    let mut summaries: Vec<EvalSummary> = vec![summarize_records("ours (default model)", &ours)?];
    if !sync.is_empty() {
        summaries.push(summarize_records("SyncMatch", &sync)?);
    }
    summaries.push(summarize_records("identity", &identity)?);
    let tables = markdown_tables(&summaries);
    println!("\n{tables}");

    // The pair with the largest motion shows the registration best.
    let shown = (0..pairs.len())
        .max_by(|&a, &b| {
            identity[a]
                .error
                .translation_cm
                .total_cmp(&identity[b].error.translation_cm)
        })
        .unwrap_or(0);
    let (i, j) = pairs[shown];
    let pair = &loaded[shown];
    let result = registrar.register(&pair.source, &pair.target)?;
    let t_ij = result.t_ij;
    let ply_path = args.out.join("aligned.ply");
    let (ns, nt) = ply::write_aligned_clouds(
        &ply_path,
        &pair.source,
        &pair.target,
        &t_ij,
        &ply::PlyOptions::default(),
    )?;
    let png_path = args.out.join("matches.png");
    let drawn = matches::write_matches_png(
        &png_path,
        &pair.source,
        &pair.target,
        &result.correspondences,
        100,
    )?;
    let t = &result.times;
    println!(
        "pair {i}-{j}: {} correspondences, confidence {:.2}; time per stage (s): prepare {:.3}, \
         features {:.3}, coarse {:.3}, fine {:.3}, pose {:.3}",
        result.correspondences.len(),
        result.confidence,
        t.prepare,
        t.features,
        t.coarse,
        t.fine,
        t.pose
    );
    println!(
        "wrote {} ({ns} source points moved into the target camera + {nt} target points)",
        ply_path.display()
    );
    println!(
        "wrote {} (the {drawn} strongest correspondences)",
        png_path.display()
    );
    write_atomic(&args.out.join("summary.md"), tables.as_bytes())?;
    write_atomic(
        &args.out.join("summary.json"),
        serde_json::to_string_pretty(&summaries)?.as_bytes(),
    )?;
    println!(
        "wrote {} and summary.json; total {:.1} s",
        args.out.join("summary.md").display(),
        total.elapsed().as_secs_f64()
    );
    Ok(())
}
