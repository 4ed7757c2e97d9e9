//! Frames per second of the synthetic renderer: one frame (ray casting, shading, sensor
//! model) at 128x128 and 256x256, with and without noise, and a full frame including
//! PNG encoding for the writer. Throughput is one element per frame, so criterion's
//! `elem/s` reads as frames per second.

use std::cell::OnceCell;
use std::hint::black_box;
use std::path::Path;

use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence, render_frame};
use anchorreg_rgbd::writer::{encode_color_png, encode_depth_png};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn bench_render(c: &mut Criterion) {
    let mut group = c.benchmark_group("render_frame");
    group.throughput(Throughput::Elements(1));
    for size in [128u32, 256] {
        for noisy in [true, false] {
            let mut settings = RenderSettings::square(size).unwrap();
            if !noisy {
                settings = settings.without_noise();
            }
            let name = format!("{size}x{size}/{}", if noisy { "noise" } else { "clean" });
            // Generated on first use, so a filtered run only builds the scenes it needs.
            let cell = OnceCell::new();
            let mut k = 0usize;
            group.bench_function(&name, |b| {
                let seq = cell.get_or_init(|| {
                    let config = SequenceConfig::for_image(size, size);
                    SyntheticSequence::generate(3, 64, &settings, &config, None).unwrap()
                });
                b.iter(|| {
                    k = (k + 1) % seq.len();
                    let r = render_frame(
                        &seq.scene,
                        &seq.poses[k],
                        &seq.lighting[k],
                        &seq.settings,
                        k as u64,
                    )
                    .unwrap();
                    black_box(r)
                })
            });
        }
    }
    group.finish();

    let mut group = c.benchmark_group("render_and_encode");
    group.throughput(Throughput::Elements(1));
    let settings = RenderSettings::square(256).unwrap();
    let cell = OnceCell::new();
    let mut k = 0usize;
    group.bench_function("256x256/noise", |b| {
        let seq = cell.get_or_init(|| {
            let config = SequenceConfig::for_image(256, 256);
            SyntheticSequence::generate(3, 64, &settings, &config, None).unwrap()
        });
        b.iter(|| {
            k = (k + 1) % seq.len();
            let f = seq.frame(k).unwrap();
            let p = Path::new("bench.png");
            let color = encode_color_png(p, &f.color, 256, 256).unwrap();
            let depth = encode_depth_png(p, &f.depth, 256, 256).unwrap();
            black_box((color, depth))
        })
    });
    group.finish();

    let mut group = c.benchmark_group("scene_generate");
    group.sample_size(10);
    for texture_size in [256usize, 512] {
        let mut seed = 0u64;
        let config = SequenceConfig {
            texture_size,
            ..SequenceConfig::default()
        };
        group.bench_function(format!("texture{texture_size}"), |b| {
            b.iter(|| {
                seed += 1;
                black_box(SyntheticSequence::generate(seed, 64, &settings, &config, None).unwrap())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
