//! Tests of the synthetic renderer: determinism, agreement with analytic geometry, the
//! ground-truth reprojection check, the sensor model, trajectory statistics and the
//! writer round trip through the 3DMatch loader.

use anchorreg_geometry::Se3;
use anchorreg_rgbd::render::scene::{Material, Scene, SceneConfig};
use anchorreg_rgbd::render::trajectory::{self, look_at};
use anchorreg_rgbd::render::{
    FrameLighting, RenderSettings, SequenceConfig, SyntheticSequence, motion_statistics,
    render_frame,
};
use anchorreg_rgbd::{RgbdFrame, loaders::threedmatch, writer::SequenceWriter};
use approx::assert_relative_eq;
use nalgebra::{Point3, Vector3};

fn test_config() -> SequenceConfig {
    SequenceConfig {
        texture_size: 64,
        ..SequenceConfig::default()
    }
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("anchorreg-render-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

mod determinism {
    use super::*;

    #[test]
    fn same_seed_same_bytes_whatever_the_thread_count() {
        let settings = RenderSettings::square(48).unwrap();
        let seq = SyntheticSequence::generate(11, 5, &settings, &test_config(), None).unwrap();
        let a = seq.frame(4).unwrap();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let three = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let b = one.install(|| seq.frame(4).unwrap());
        let again = SyntheticSequence::generate(11, 5, &settings, &test_config(), None).unwrap();
        let c = three.install(|| again.frame(4).unwrap());
        for other in [&b, &c] {
            assert_eq!(a.color, other.color);
            assert_eq!(
                a.depth.iter().map(|z| z.to_bits()).collect::<Vec<_>>(),
                other.depth.iter().map(|z| z.to_bits()).collect::<Vec<_>>()
            );
            assert_eq!(a.pose, other.pose);
        }
        let other_seed =
            SyntheticSequence::generate(12, 5, &settings, &test_config(), None).unwrap();
        assert_ne!(a.color, other_seed.frame(4).unwrap().color);
    }

    #[test]
    fn written_files_are_byte_identical() {
        let settings = RenderSettings::square(32).unwrap();
        let mut dirs = Vec::new();
        for run in 0..2 {
            let seq = SyntheticSequence::generate(5, 3, &settings, &test_config(), None).unwrap();
            let dir = temp_dir(&format!("bytes-{run}"));
            let w = SequenceWriter::create(&dir, &settings.camera).unwrap();
            for k in 0..3 {
                w.write_frame(k, &seq.frame(k).unwrap()).unwrap();
            }
            dirs.push(dir);
        }
        let mut names: Vec<_> = std::fs::read_dir(&dirs[0])
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        names.sort();
        assert_eq!(names.len(), 1 + 3 * 3);
        for name in names {
            let a = std::fs::read(dirs[0].join(&name)).unwrap();
            let b = std::fs::read(dirs[1].join(&name)).unwrap();
            assert_eq!(a, b, "{name:?} differs between runs");
        }
        for d in dirs {
            std::fs::remove_dir_all(d).unwrap();
        }
    }
}

mod geometry {
    use super::*;

    /// A room without furniture, one material everywhere.
    fn empty_room(size: Vector3<f32>) -> Scene {
        let cfg = SceneConfig {
            texture_size: 16,
            texture_count: 4,
            photo_fraction: 0.0,
        };
        let mut s = Scene::generate(3, &cfg, None).unwrap();
        s.objects.clear();
        s.size = size;
        s.materials = vec![Material {
            texture: 0,
            texel_size: 0.01,
            specular: 0.0,
        }];
        s.room_materials = [0; 6];
        s
    }

    #[test]
    fn depth_of_a_wall_is_distance_over_cos() {
        let scene = empty_room(Vector3::new(6.0, 10.0, 10.0));
        let settings = RenderSettings::square(64).unwrap().without_noise();
        let cam = settings.camera;
        let eye = Vector3::new(3.0, 5.0, 5.0);
        let wall_distance = 3.0; // the +x wall at x = 6
        for yaw_deg in [0.0f64, 12.0, -20.0] {
            let yaw = yaw_deg.to_radians();
            let target = eye + Vector3::new(yaw.cos(), yaw.sin(), 0.0);
            let pose = look_at(&eye, &target, 0.0).unwrap();
            let lighting = FrameLighting::neutral(scene.lights.len());
            let r = render_frame(&scene, &pose, &lighting, &settings, 1).unwrap();
            // The wall normal (-x) in the camera frame.
            let n_c = pose.rotation.inverse().act(&Vector3::new(1.0, 0.0, 0.0));
            for v in 0..cam.height as usize {
                for u in 0..cam.width as usize {
                    let d = Vector3::new(
                        (u as f64 - cam.cx) / cam.fx,
                        (v as f64 - cam.cy) / cam.fy,
                        1.0,
                    );
                    // z-depth of the ray d (unit z) hitting the plane n . x = D.
                    let expected = wall_distance / n_c.dot(&d);
                    let got = r.depth[v * cam.width as usize + u] as f64;
                    assert_relative_eq!(got, expected, max_relative = 2e-6);
                }
            }
            if yaw_deg == 0.0 {
                assert!(r.depth.iter().all(|z| (*z - 3.0).abs() < 1e-5));
            }
        }
    }

    #[test]
    fn range_limits_clear_far_and_near_depth() {
        let scene = empty_room(Vector3::new(9.0, 4.0, 3.0));
        let mut settings = RenderSettings::square(32).unwrap().without_noise();
        let eye = Vector3::new(1.0, 2.0, 1.5);
        let pose = look_at(&eye, &(eye + Vector3::x()), 0.0).unwrap();
        let lighting = FrameLighting::neutral(scene.lights.len());
        // The far wall is 8 m away: beyond 6 m nothing is valid at the image centre.
        let r = render_frame(&scene, &pose, &lighting, &settings, 1).unwrap();
        assert_eq!(r.depth[16 * 32 + 16], 0.0);
        settings.max_depth = 10.0;
        let r = render_frame(&scene, &pose, &lighting, &settings, 1).unwrap();
        assert_relative_eq!(r.depth[16 * 32 + 16], 8.0 / 1.0, max_relative = 1e-5);
        // A camera outside the room is an error, not a blank frame.
        let outside = look_at(&Vector3::new(-1.0, 2.0, 1.5), &eye, 0.0).unwrap();
        assert!(render_frame(&scene, &outside, &lighting, &settings, 1).is_err());
        let wrong_lights = FrameLighting::neutral(scene.lights.len() + 1);
        assert!(render_frame(&scene, &pose, &wrong_lights, &settings, 1).is_err());
    }

    /// Median |z_pred - z_j| of frame i's depth moved into frame j by `t_ij` and
    /// compared with frame j's depth (bilinear where its four neighbours agree), and the
    /// number of compared pixels.
    fn reprojection_residual(fi: &RgbdFrame, fj: &RgbdFrame, t_ij: &Se3) -> (f64, usize) {
        let cam = fj.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut residuals = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let z = fi.depth_at(u, v);
                if z <= 0.0 {
                    continue;
                }
                let p = fi.camera.backproject(u as f64, v as f64, z as f64);
                let q = t_ij.transform_point(&Point3::from(p.coords));
                let Some(px) = cam.project(&q) else { continue };
                let (x0, y0) = (px.x.floor(), px.y.floor());
                if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= w as f64 || y0 + 1.0 >= h as f64 {
                    continue;
                }
                let (ix, iy) = (x0 as usize, y0 as usize);
                let n = [
                    fj.depth_at(ix, iy),
                    fj.depth_at(ix + 1, iy),
                    fj.depth_at(ix, iy + 1),
                    fj.depth_at(ix + 1, iy + 1),
                ];
                let lo = n.iter().copied().fold(f32::MAX, f32::min);
                let hi = n.iter().copied().fold(f32::MIN, f32::max);
                if lo <= 0.0 || hi - lo > 0.05 * lo {
                    continue;
                }
                let (ax, ay) = (px.x - x0, px.y - y0);
                let top = n[0] as f64 * (1.0 - ax) + n[1] as f64 * ax;
                let bottom = n[2] as f64 * (1.0 - ax) + n[3] as f64 * ax;
                let zj = top * (1.0 - ay) + bottom * ay;
                residuals.push((q.z - zj).abs());
            }
        }
        let count = residuals.len();
        if count == 0 {
            return (f64::INFINITY, 0);
        }
        residuals.sort_by(f64::total_cmp);
        (residuals[count / 2], count)
    }

    #[test]
    fn ground_truth_poses_reproject_rendered_depth() {
        let settings = RenderSettings::square(96).unwrap().without_noise();
        for seed in [1u64, 2] {
            let seq =
                SyntheticSequence::generate(seed, 21, &settings, &test_config(), None).unwrap();
            let clip = seq.clip(&[0, 20]).unwrap();
            let (fi, fj) = (&clip.frames[0], &clip.frames[1]);
            let t_ij = Se3::relative(fi.pose.as_ref().unwrap(), fj.pose.as_ref().unwrap());
            let (good, n_good) = reprojection_residual(fi, fj, &t_ij);
            let (bad, _) = reprojection_residual(fi, fj, &t_ij.inverse());
            assert!(
                n_good > 96 * 96 / 4,
                "seed {seed}: only {n_good} pixels overlap"
            );
            assert!(
                good < 0.01,
                "seed {seed}: median residual {good} m with the true pose"
            );
            assert!(
                bad > 10.0 * good && bad > 0.02,
                "seed {seed}: inverted pose gives {bad} m"
            );
        }
    }
}

mod sensor {
    use super::*;

    #[test]
    fn noisy_depth_stays_close_to_the_truth_and_has_holes() {
        let clean_settings = RenderSettings::square(96).unwrap().without_noise();
        let noisy_settings = RenderSettings::square(96).unwrap();
        let clean = SyntheticSequence::generate(4, 1, &clean_settings, &test_config(), None)
            .unwrap()
            .frame(0)
            .unwrap();
        let noisy = SyntheticSequence::generate(4, 1, &noisy_settings, &test_config(), None)
            .unwrap()
            .frame(0)
            .unwrap();
        assert_eq!(clean.pose, noisy.pose);
        let n = clean.depth.len();
        let holes = noisy.depth.iter().filter(|z| **z == 0.0).count();
        let clean_holes = clean.depth.iter().filter(|z| **z == 0.0).count();
        assert!(
            holes > clean_holes,
            "noise must add holes ({holes} vs {clean_holes})"
        );
        assert!(holes < n / 2, "too many holes: {holes} of {n}");
        let mut diffs: Vec<f32> = clean
            .depth
            .iter()
            .zip(&noisy.depth)
            .filter(|(a, b)| **a > 0.0 && **b > 0.0)
            .map(|(a, b)| (a - b).abs())
            .collect();
        diffs.sort_by(f32::total_cmp);
        let median = diffs[diffs.len() / 2];
        assert!(
            median > 1e-4 && median < 0.02,
            "median |noisy - clean| = {median}"
        );
        // Colour noise changes pixels by a few levels only.
        let mean_abs: f64 = clean
            .color
            .iter()
            .zip(&noisy.color)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / clean.color.len() as f64;
        assert!(
            mean_abs > 0.3 && mean_abs < 6.0,
            "mean colour change {mean_abs}"
        );
    }

    #[test]
    fn frames_have_texture_and_lighting_changes() {
        let settings = RenderSettings::square(64).unwrap();
        let seq = SyntheticSequence::generate(9, 120, &settings, &test_config(), None).unwrap();
        let f = seq.frame(0).unwrap();
        let lum: Vec<f64> = f
            .color
            .chunks(3)
            .map(|p| 0.3 * p[0] as f64 + 0.6 * p[1] as f64 + 0.1 * p[2] as f64)
            .collect();
        let mean = lum.iter().sum::<f64>() / lum.len() as f64;
        let sd = (lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len() as f64).sqrt();
        assert!(mean > 20.0 && mean < 235.0, "mean brightness {mean}");
        assert!(sd > 8.0, "image has too little contrast (sd {sd})");
        let exposures: Vec<f32> = seq.lighting.iter().map(|l| l.exposure).collect();
        let (lo, hi) = exposures
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &e| (a.min(e), b.max(e)));
        assert!(hi / lo > 1.05, "exposure never changes: {lo}..{hi}");
    }
}

mod motion {
    use super::*;

    #[test]
    fn twenty_frame_motion_matches_real_scans() {
        let cfg = SceneConfig {
            texture_size: 8,
            ..SceneConfig::default()
        };
        let mut poses_all = Vec::new();
        let mut stats_all = Vec::new();
        for seed in 0..8u64 {
            let scene = Scene::generate(seed, &cfg, None).unwrap();
            let poses = trajectory::handheld(&scene, 900, seed + 100, &Default::default()).unwrap();
            stats_all.push(motion_statistics(&poses, 20).unwrap());
            poses_all.push(poses);
        }
        // Pool all pairs (pairs never straddle two trajectories).
        let mut rot = Vec::new();
        let mut trans = Vec::new();
        for poses in &poses_all {
            for w in 0..poses.len() - 20 {
                let rel = Se3::relative(&poses[w], &poses[w + 20]);
                let c = ((rel.rotation.matrix().trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
                rot.push(c.acos().to_degrees());
                trans.push(rel.translation.norm());
            }
        }
        rot.sort_by(f64::total_cmp);
        trans.sort_by(f64::total_cmp);
        let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p) as usize];
        let (mr, mt) = (q(&rot, 0.5), q(&trans, 0.5));
        let (pr, pt) = (q(&rot, 0.9), q(&trans, 0.9));
        eprintln!("20-frame motion: median {mr:.2} deg {mt:.3} m, p90 {pr:.2} deg {pt:.3} m");
        eprintln!("per trajectory: {stats_all:?}");
        // Real 3DMatch: median about 6-7 degrees and 13-15 cm, tails to 15 deg / 30 cm.
        assert!((5.0..=8.5).contains(&mr), "median rotation {mr}");
        assert!((0.11..=0.17).contains(&mt), "median translation {mt}");
        assert!((9.0..=18.0).contains(&pr), "p90 rotation {pr}");
        assert!((0.18..=0.35).contains(&pt), "p90 translation {pt}");
    }
}

mod writer {
    use super::*;

    #[test]
    fn round_trip_through_the_3dmatch_loader() {
        let settings = RenderSettings::kinect(40, 30).unwrap();
        let seq = SyntheticSequence::generate(21, 3, &settings, &test_config(), None).unwrap();
        let dir = temp_dir("roundtrip");
        let w = SequenceWriter::create(&dir, &settings.camera).unwrap();
        let frames: Vec<RgbdFrame> = (0..3).map(|k| seq.frame(k).unwrap()).collect();
        for (k, f) in frames.iter().enumerate() {
            w.write_frame(k, f).unwrap();
        }
        let loaded = threedmatch::open(&dir).unwrap();
        assert_eq!(loaded.len(), 3);
        let cam = loaded.camera();
        assert_relative_eq!(cam.fx, settings.camera.fx, max_relative = 1e-9);
        assert_relative_eq!(cam.fy, settings.camera.fy, max_relative = 1e-9);
        assert_relative_eq!(cam.cx, settings.camera.cx, max_relative = 1e-9);
        assert_relative_eq!(cam.cy, settings.camera.cy, max_relative = 1e-9);
        assert_eq!((cam.width, cam.height), (40, 30));
        for (k, f) in frames.iter().enumerate() {
            let g = loaded.load(k).unwrap();
            assert_eq!(g.color, f.color);
            for (a, b) in f.depth.iter().zip(&g.depth) {
                if *a == 0.0 {
                    assert_eq!(*b, 0.0);
                } else {
                    assert!((a - b).abs() <= 0.0005 + 1e-6, "depth {a} read back as {b}");
                }
            }
            let (p, q) = (f.pose.unwrap(), g.pose.unwrap());
            assert_relative_eq!(p.to_matrix4(), q.to_matrix4(), epsilon = 1e-8);
        }
        // No temporary files are left behind.
        let leftovers = std::fs::read_dir(&dir)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .ends_with(".tmp")
            })
            .count();
        assert_eq!(leftovers, 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn writer_rejects_frames_it_cannot_write() {
        let settings = RenderSettings::square(16).unwrap();
        let seq = SyntheticSequence::generate(2, 1, &settings, &test_config(), None).unwrap();
        let dir = temp_dir("reject");
        let w = SequenceWriter::create(&dir, &settings.camera).unwrap();
        let mut f = seq.frame(0).unwrap();
        f.depth.pop();
        assert!(w.write_frame(0, &f).is_err());
        let mut f = seq.frame(0).unwrap();
        f.pose = None;
        assert!(w.write_frame(0, &f).is_err());
        let mut f = seq.frame(0).unwrap();
        f.camera.fx += 1.0;
        assert!(w.write_frame(0, &f).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

mod photos {
    use super::*;
    use anchorreg_rgbd::render::PhotoLibrary;

    #[test]
    fn textures_can_be_cropped_from_a_photo_folder() {
        let dir = temp_dir("photos");
        // A "photograph": a smooth red-blue gradient.
        let img = image::RgbImage::from_fn(96, 64, |x, y| {
            image::Rgb([200, (x * 2) as u8, (y * 3) as u8])
        });
        img.save(dir.join("a.png")).unwrap();
        std::fs::write(dir.join("notes.txt"), "not an image").unwrap();
        let lib = PhotoLibrary::load(&dir).unwrap();
        assert_eq!(lib.len(), 1);
        let cfg = SceneConfig {
            texture_size: 32,
            photo_fraction: 1.0,
            ..SceneConfig::default()
        };
        let scene = Scene::generate(1, &cfg, Some(&lib)).unwrap();
        // Every non-dark texture is a crop: red dominates its mean colour.
        let reddish = scene
            .textures
            .iter()
            .filter(|t| {
                let m = t.mean();
                m[0] > 2.0 * m[1] && m[0] > 0.3
            })
            .count();
        assert!(
            reddish >= scene.textures.len() - 1,
            "{reddish} of {}",
            scene.textures.len()
        );
        // A corrupt image is an error naming the file; an empty folder too.
        std::fs::write(dir.join("b.jpg"), b"garbage").unwrap();
        let err = PhotoLibrary::load(&dir).unwrap_err();
        assert!(err.to_string().contains("b.jpg"), "{err}");
        let empty = temp_dir("photos-empty");
        assert!(PhotoLibrary::load(&empty).is_err());
        std::fs::remove_dir_all(dir).unwrap();
        std::fs::remove_dir_all(empty).unwrap();
    }
}
