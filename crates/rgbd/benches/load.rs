//! Frames per second for reading one 640x480 SUN3D frame (PNG colour and 16-bit depth)
//! and preparing it for the network (centre crop, resize to 128 or 256, ImageNet
//! normalisation), and the same for a ScanNet-layout copy of that frame (1296x968 JPEG
//! colour resampled onto the 640x480 depth grid). Reads the repository's sample
//! `data/samples/sun3d-office-fragment`.

use std::hint::black_box;
use std::path::PathBuf;

use anchorreg_rgbd::loaders::{scannet, threedmatch};
use anchorreg_rgbd::preprocess::{PreprocessConfig, normalize_chw, preprocess};
use anchorreg_rgbd::samples::{SUN3D_OFFICE_FRAGMENT, sample_dir};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn sun3d() -> PathBuf {
    sample_dir(SUN3D_OFFICE_FRAGMENT)
}

fn bench_load(c: &mut Criterion) {
    let seq = threedmatch::open(&sun3d()).expect("the SUN3D sample opens");
    let mut group = c.benchmark_group("load_640x480");
    group.throughput(Throughput::Elements(1));
    group.bench_function("decode", |b| {
        b.iter(|| black_box(seq.load(black_box(0)).expect("frame loads")))
    });
    for size in [128u32, 256] {
        let cfg = PreprocessConfig::new(size).with_depth_range(0.1, 6.0);
        group.bench_function(format!("decode_preprocess_{size}"), |b| {
            b.iter(|| {
                let f = seq.load(black_box(0)).expect("frame loads");
                let p = preprocess(&f, &cfg).expect("preprocesses");
                black_box(normalize_chw(&p).expect("normalises"))
            })
        });
    }
    group.finish();

    let frame = seq.load(0).expect("frame loads");
    let mut group = c.benchmark_group("preprocess_640x480");
    group.throughput(Throughput::Elements(1));
    for size in [128u32, 256] {
        let cfg = PreprocessConfig::new(size);
        group.bench_function(format!("to_{size}"), |b| {
            b.iter(|| {
                let p = preprocess(black_box(&frame), &cfg).expect("preprocesses");
                black_box(normalize_chw(&p).expect("normalises"))
            })
        });
    }
    group.finish();
}

/// Writes a one-frame ScanNet-layout scene from SUN3D frame 0 (colour enlarged to
/// 1296x968 with matching intrinsics) and returns its directory.
fn scannet_fixture() -> PathBuf {
    let src = sun3d();
    let root = std::env::temp_dir().join(format!("anchorreg-load-bench-{}", std::process::id()));
    let scene = root.join("scene0000_00");
    for sub in ["color", "depth", "pose", "intrinsic"] {
        std::fs::create_dir_all(scene.join(sub)).expect("temp dir");
    }
    let k = |f: f64, cx: f64, cy: f64| format!("{f} 0 {cx} 0\n0 {f} {cy} 0\n0 0 1 0\n0 0 0 1\n");
    let s = 1296.0 / 640.0;
    std::fs::write(
        scene.join("intrinsic/intrinsic_depth.txt"),
        k(570.342205, 320.0, 240.0),
    )
    .expect("write");
    std::fs::write(
        scene.join("intrinsic/intrinsic_color.txt"),
        k(570.342205 * s, 320.5 * s - 0.5, 240.5 * 968.0 / 480.0 - 0.5),
    )
    .expect("write");
    let color = image::open(src.join("frame-003160.color.png")).expect("colour decodes");
    let color = color.resize_exact(1296, 968, image::imageops::FilterType::Triangle);
    color
        .to_rgb8()
        .save(scene.join("color/0.jpg"))
        .expect("jpeg encodes");
    std::fs::copy(
        src.join("frame-003160.depth.png"),
        scene.join("depth/0.png"),
    )
    .expect("copy");
    std::fs::copy(src.join("frame-003160.pose.txt"), scene.join("pose/0.txt")).expect("copy");
    scene
}

fn bench_scannet(c: &mut Criterion) {
    let scene = scannet_fixture();
    let seq = scannet::open(&scene).expect("fixture opens");
    let mut group = c.benchmark_group("load_scannet_1296x968_to_640x480");
    group.throughput(Throughput::Elements(1));
    group.bench_function("decode_register", |b| {
        b.iter(|| black_box(seq.load(black_box(0)).expect("frame loads")))
    });
    let cfg = PreprocessConfig::new(256);
    group.bench_function("decode_register_preprocess_256", |b| {
        b.iter(|| {
            let f = seq.load(black_box(0)).expect("frame loads");
            let p = preprocess(&f, &cfg).expect("preprocesses");
            black_box(normalize_chw(&p).expect("normalises"))
        })
    });
    group.finish();
    if let Some(root) = scene.parent() {
        std::fs::remove_dir_all(root).ok();
    }
}

criterion_group!(benches, bench_load, bench_scannet);
criterion_main!(benches);
