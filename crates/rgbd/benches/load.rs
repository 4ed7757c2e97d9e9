//! Frames per second for reading one 640x480 SUN3D frame (PNG colour and 16-bit depth)
//! and preparing it for the network (centre crop, resize to 128 or 256, ImageNet
//! normalisation). Reads `../shared/data/sun3d-office-fragment`.

use std::hint::black_box;
use std::path::PathBuf;

use anchorreg_rgbd::loaders::threedmatch;
use anchorreg_rgbd::preprocess::{PreprocessConfig, normalize_chw, preprocess};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn sun3d() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/sun3d-office-fragment"
    ))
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

criterion_group!(benches, bench_load);
criterion_main!(benches);
