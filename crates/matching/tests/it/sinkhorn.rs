//! Forward Sinkhorn: marginals, the dustbin, agreement of the fast path with the log-domain
//! reference, stability at large scores, batching and input validation.

use anchorreg_matching::MatchingError;
use anchorreg_matching::sinkhorn::{
    SinkhornOptions, SinkhornOutput, SinkhornProblem, SinkhornScalar, sinkhorn, sinkhorn_batch,
    sinkhorn_into, sinkhorn_log,
};
use approx::assert_relative_eq;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_scores(rng: &mut ChaCha8Rng, m: usize, n: usize, scale: f64) -> Vec<f64> {
    (0..m * n)
        .map(|_| scale * rng.random_range(-1.0..1.0))
        .collect()
}

/// Row and column sums of the augmented plan.
fn sums<T: SinkhornScalar>(out: &SinkhornOutput<T>) -> (Vec<f64>, Vec<f64>) {
    let (r, c) = (out.rows + 1, out.cols + 1);
    let mut rows = vec![0.0; r];
    let mut cols = vec![0.0; c];
    for i in 0..r {
        for j in 0..c {
            let p = out.at(i, j).to_f64();
            rows[i] += p;
            cols[j] += p;
        }
    }
    (rows, cols)
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

mod marginals {
    use super::*;

    #[test]
    fn slack_marginals_hold_for_both_paths() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for &(m, n) in &[(1, 1), (3, 7), (16, 5), (40, 40)] {
            let s = random_scores(&mut rng, m, n, 3.0);
            let problem = SinkhornProblem::new(&s, m, n, 0.3);
            let opts = SinkhornOptions::to_tolerance(1e-10, 5000);
            for out in [
                sinkhorn_log(&problem, &opts).unwrap(),
                sinkhorn(&problem, &opts).unwrap(),
            ] {
                assert!(out.converged, "{m}x{n}: error {}", out.marginal_error);
                let (rows, cols) = sums(&out);
                for i in 0..m {
                    assert_relative_eq!(rows[i], 1.0, max_relative = 1e-9);
                }
                assert_relative_eq!(rows[m], n as f64, max_relative = 1e-9);
                for j in 0..n {
                    assert_relative_eq!(cols[j], 1.0, max_relative = 1e-9);
                }
                assert_relative_eq!(cols[n], m as f64, max_relative = 1e-9);
            }
        }
    }

    #[test]
    fn custom_marginals_hold() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (m, n) = (6, 9);
        let s = random_scores(&mut rng, m, n, 2.0);
        let a: Vec<f64> = (0..=m).map(|_| rng.random_range(0.5..2.0)).collect();
        let mut b: Vec<f64> = (0..=n).map(|_| rng.random_range(0.5..2.0)).collect();
        let scale = a.iter().sum::<f64>() / b.iter().sum::<f64>();
        b.iter_mut().for_each(|x| *x *= scale);
        let problem = SinkhornProblem::new(&s, m, n, -0.5).with_marginals(&a, &b);
        let out = sinkhorn(&problem, &SinkhornOptions::to_tolerance(1e-11, 5000)).unwrap();
        let (rows, cols) = sums(&out);
        assert!(max_abs_diff(&rows, &a) < 1e-9);
        assert!(max_abs_diff(&cols, &b) < 1e-9);
    }

    #[test]
    fn plan_equals_exp_of_scores_plus_duals() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (m, n) = (5, 4);
        let s = random_scores(&mut rng, m, n, 4.0);
        let alpha = 0.7;
        for out in [
            sinkhorn(
                &SinkhornProblem::new(&s, m, n, alpha),
                &SinkhornOptions::default(),
            )
            .unwrap(),
            sinkhorn_log(
                &SinkhornProblem::new(&s, m, n, alpha),
                &SinkhornOptions::default(),
            )
            .unwrap(),
        ] {
            for i in 0..=m {
                for j in 0..=n {
                    let sij = if i < m && j < n { s[i * n + j] } else { alpha };
                    let expect = (sij + out.log_row_duals[i] + out.log_col_duals[j]).exp();
                    assert_relative_eq!(out.at(i, j), expect, max_relative = 1e-12);
                }
            }
        }
    }

    #[test]
    fn early_stop_reports_the_iterations_used() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let s = random_scores(&mut rng, 20, 30, 1.0);
        let problem = SinkhornProblem::new(&s, 20, 30, 0.0);
        let loose = sinkhorn(&problem, &SinkhornOptions::to_tolerance(1e-3, 1000)).unwrap();
        let tight = sinkhorn(&problem, &SinkhornOptions::to_tolerance(1e-12, 1000)).unwrap();
        assert!(loose.iterations < tight.iterations);
        assert!(loose.marginal_error <= 1e-3 && tight.marginal_error <= 1e-12);
        let fixed = sinkhorn(&problem, &SinkhornOptions::fixed(7)).unwrap();
        assert_eq!(fixed.iterations, 7);
        let reference = sinkhorn_log(&problem, &SinkhornOptions::to_tolerance(1e-3, 1000)).unwrap();
        assert_eq!(reference.iterations, loose.iterations);
    }

    #[test]
    fn iteration_cap_leaves_converged_false() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let s = random_scores(&mut rng, 10, 10, 20.0);
        let out = sinkhorn(
            &SinkhornProblem::new(&s, 10, 10, 0.0),
            &SinkhornOptions::fixed(2),
        )
        .unwrap();
        assert_eq!(out.iterations, 2);
        assert!(!out.converged);
        assert!(out.marginal_error > 0.0 && out.marginal_error.is_finite());
    }
}

mod dustbin {
    use super::*;

    #[test]
    fn low_scoring_block_goes_to_the_dustbin() {
        // Rows 0..4 match columns 0..4 on the diagonal; rows 4..8 score very low against
        // everything, so their mass belongs in the dustbin column.
        let (m, n) = (8, 6);
        let mut s = vec![-10.0; m * n];
        for k in 0..4 {
            s[k * n + k] = 12.0;
        }
        let out = sinkhorn(
            &SinkhornProblem::new(&s, m, n, 0.0),
            &SinkhornOptions::to_tolerance(1e-10, 2000),
        )
        .unwrap();
        for i in 0..4 {
            assert!(
                out.at(i, i) > 0.99,
                "row {i} keeps its match: {}",
                out.at(i, i)
            );
        }
        for i in 4..m {
            assert!(
                out.at(i, n) > 0.99,
                "row {i} goes to the dustbin: {}",
                out.at(i, n)
            );
        }
        // Columns 4, 5 have no good partner either.
        for j in 4..n {
            assert!(
                out.at(m, j) > 0.99,
                "column {j} goes to the dustbin: {}",
                out.at(m, j)
            );
        }
    }

    #[test]
    fn dustbin_score_trades_matches_against_the_dustbin() {
        let s = [3.0, -3.0, -3.0, 3.0];
        let opts = SinkhornOptions::to_tolerance(1e-12, 2000);
        let low = sinkhorn(&SinkhornProblem::new(&s, 2, 2, -5.0), &opts).unwrap();
        let high = sinkhorn(&SinkhornProblem::new(&s, 2, 2, 10.0), &opts).unwrap();
        assert!(low.at(0, 0) > 0.9);
        assert!(high.at(0, 0) < 0.1 && high.at(0, 2) > 0.9);
    }
}

mod agreement {
    use super::*;

    #[test]
    fn kernel_rebuilt_by_rescaling_or_by_exponentials_matches_the_reference() {
        // Score spans on both sides of the rescaling's limit (row kernels of at least TINY:
        // spans below about 667 in f64 and 69 in f32).
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        for scale in [300.0, 340.0, 400.0] {
            let s = random_scores(&mut rng, 40, 30, scale);
            let problem = SinkhornProblem::new(&s, 40, 30, 0.0);
            let opts = SinkhornOptions::fixed(15);
            let fast = sinkhorn(&problem, &opts).unwrap();
            let reference = sinkhorn_log(&problem, &opts).unwrap();
            let d = max_abs_diff(&fast.plan, &reference.plan);
            assert!(d < 1e-9, "f64 scale {scale}: {d}");
        }
        for scale in [20.0f32, 34.0, 40.0] {
            let s: Vec<f32> = random_scores(&mut rng, 40, 30, f64::from(scale))
                .iter()
                .map(|x| *x as f32)
                .collect();
            let problem = SinkhornProblem::new(&s, 40, 30, 0.0);
            let opts = SinkhornOptions::fixed(15);
            let fast = sinkhorn(&problem, &opts).unwrap();
            let reference = sinkhorn_log(&problem, &opts).unwrap();
            let d = fast
                .plan
                .iter()
                .zip(&reference.plan)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(d < 1e-4, "f32 scale {scale}: {d}");
        }
    }

    #[test]
    fn a_reused_plan_buffer_gives_the_same_plan_whatever_it_held() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        // Too short, too long and poisoned buffers; a large problem runs chunked in parallel.
        for (m, n, buffer) in [
            (9, 4, vec![f64::NAN; 3]),
            (9, 4, vec![f64::INFINITY; 500]),
            (300, 280, vec![-1.0; 301 * 281]),
        ] {
            let s = random_scores(&mut rng, m, n, 4.0);
            let problem = SinkhornProblem::new(&s, m, n, 0.2);
            let opts = SinkhornOptions::to_tolerance(1e-9, 30);
            let fresh = sinkhorn(&problem, &opts).unwrap();
            let reused = sinkhorn_into(&problem, &opts, buffer).unwrap();
            assert_eq!(reused.plan.len(), (m + 1) * (n + 1));
            assert_eq!(reused, fresh, "{m} x {n}");
        }
    }

    #[test]
    fn fast_matches_reference_f64_iterate_for_iterate() {
        let mut rng = ChaCha8Rng::seed_from_u64(20);
        for &(m, n, scale, iters) in &[
            (7, 5, 1.0, 3),
            (33, 64, 5.0, 50),
            (200, 180, 2.0, 20),
            (130, 300, 30.0, 40),
        ] {
            let s = random_scores(&mut rng, m, n, scale);
            let problem = SinkhornProblem::new(&s, m, n, 0.1);
            let opts = SinkhornOptions::fixed(iters);
            let fast = sinkhorn(&problem, &opts).unwrap();
            let reference = sinkhorn_log(&problem, &opts).unwrap();
            assert_eq!(fast.iterations, reference.iterations);
            let d = max_abs_diff(&fast.plan, &reference.plan);
            assert!(d < 1e-12, "{m}x{n} scale {scale}: max difference {d}");
            assert_relative_eq!(
                fast.marginal_error,
                reference.marginal_error,
                max_relative = 1e-6,
                epsilon = 1e-13
            );
        }
    }

    #[test]
    fn fast_matches_reference_f32() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (m, n) = (150, 120);
        let s: Vec<f32> = random_scores(&mut rng, m, n, 4.0)
            .iter()
            .map(|x| *x as f32)
            .collect();
        let problem = SinkhornProblem::new(&s, m, n, 0.0_f32);
        let opts = SinkhornOptions::fixed(100);
        let fast = sinkhorn(&problem, &opts).unwrap();
        let reference = sinkhorn_log(&problem, &opts).unwrap();
        let num: f64 = fast
            .plan
            .iter()
            .zip(&reference.plan)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum();
        let den: f64 = reference.plan.iter().map(|b| (*b as f64).powi(2)).sum();
        assert!(
            (num / den).sqrt() < 1e-5,
            "relative difference {}",
            (num / den).sqrt()
        );
    }

    #[test]
    fn f32_and_f64_agree() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let (m, n) = (40, 50);
        let s = random_scores(&mut rng, m, n, 3.0);
        let s32: Vec<f32> = s.iter().map(|x| *x as f32).collect();
        let opts = SinkhornOptions::to_tolerance(1e-5, 1000);
        let a = sinkhorn(&SinkhornProblem::new(&s, m, n, 0.0), &opts).unwrap();
        let b = sinkhorn(&SinkhornProblem::new(&s32, m, n, 0.0), &opts).unwrap();
        for (x, y) in a.plan.iter().zip(&b.plan) {
            assert_relative_eq!(*x, *y as f64, epsilon = 1e-4);
        }
    }

    #[test]
    fn batch_matches_single_calls() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let shapes = [(3, 4), (10, 10), (1, 9), (25, 17), (200, 190)];
        let mats: Vec<Vec<f64>> = shapes
            .iter()
            .map(|&(m, n)| random_scores(&mut rng, m, n, 2.0))
            .collect();
        let problems: Vec<_> = shapes
            .iter()
            .zip(&mats)
            .map(|(&(m, n), s)| SinkhornProblem::new(s, m, n, 0.2))
            .collect();
        let opts = SinkhornOptions::default();
        let batch = sinkhorn_batch(&problems, &opts);
        for (p, b) in problems.iter().zip(batch) {
            assert_eq!(b.unwrap(), sinkhorn(p, &opts).unwrap());
        }
    }
}

mod mutual_best {
    use super::*;
    use anchorreg_matching::hard_match::mutual_best_augmented;
    use anchorreg_matching::sinkhorn::sinkhorn_into_with_mutual_best;

    /// Scores with rows `dup_rows.1` a copy of `dup_rows.0` and column `dup_cols.1` a copy
    /// of `dup_cols.0`: their plan entries tie exactly, so the first index must win.
    fn tied_scores(
        rng: &mut ChaCha8Rng,
        m: usize,
        n: usize,
        dup_rows: (usize, usize),
        dup_cols: (usize, usize),
    ) -> Vec<f32> {
        let mut s: Vec<f32> = (0..m * n).map(|_| rng.random_range(-4.0..4.0)).collect();
        for i in 0..m {
            s[i * n + dup_cols.1] = s[i * n + dup_cols.0];
        }
        let (a, b) = dup_rows;
        let row: Vec<f32> = s[a * n..(a + 1) * n].to_vec();
        s[b * n..(b + 1) * n].copy_from_slice(&row);
        // Make the copied row's best column the copied column, with a large score, so
        // that the ties decide matches.
        s[a * n + dup_cols.0] = 9.0;
        s[a * n + dup_cols.1] = 9.0;
        s[b * n + dup_cols.0] = 9.0;
        s[b * n + dup_cols.1] = 9.0;
        s
    }

    #[test]
    fn matches_equal_the_separate_scan_of_the_plan_ties_included() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        // Small (one chunk) and large (many chunks, run in parallel) problems; the
        // duplicated rows fall in one chunk and in different chunks.
        for (m, n, dup_rows, dup_cols, threshold) in [
            (6, 5, (1, 4), (0, 3), 0.0),
            (300, 280, (3, 250), (7, 200), 0.0),
            (300, 280, (10, 11), (100, 101), 0.05),
            (257, 1, (0, 256), (0, 0), 0.0),
        ] {
            let s = tied_scores(&mut rng, m, n, dup_rows, dup_cols);
            let problem = SinkhornProblem::new(&s, m, n, 0.5);
            let opts = SinkhornOptions::to_tolerance(1e-5, 3);
            let plain = sinkhorn_into(&problem, &opts, Vec::new()).unwrap();
            let (out, matches) =
                sinkhorn_into_with_mutual_best(&problem, &opts, vec![f32::NAN; 7], threshold)
                    .unwrap();
            assert_eq!(out, plain, "{m} x {n}: the plan is unchanged");
            let expected = mutual_best_augmented(&out.plan, m, n, threshold);
            assert_eq!(matches, expected, "{m} x {n}");
            assert!(!matches.is_empty());
            if n > 1 {
                // The tied pair: the first row and the first column of the copies.
                assert!(
                    matches
                        .iter()
                        .any(|&(i, j, _)| (i, j) == (dup_rows.0, dup_cols.0))
                );
                assert!(!matches.iter().any(|&(i, _, _)| i == dup_rows.1));
            }
        }
    }

    #[test]
    fn thresholds_give_the_separate_scans_matches_and_empty_sides_the_same_error() {
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        for (m, n) in [(0, 4), (4, 0), (0, 0), (1, 1), (40, 60)] {
            let s: Vec<f32> = (0..m * n).map(|_| rng.random_range(-3.0..3.0)).collect();
            let problem = SinkhornProblem::new(&s, m, n, 0.0);
            let opts = SinkhornOptions::fixed(10);
            if m == 0 || n == 0 {
                let fused = sinkhorn_into_with_mutual_best(&problem, &opts, Vec::new(), 0.0);
                let plain = sinkhorn_into(&problem, &opts, Vec::new());
                assert_eq!(
                    fused.unwrap_err().to_string(),
                    plain.unwrap_err().to_string()
                );
                continue;
            }
            for threshold in [0.0, 0.3, 2.0] {
                let (out, matches) =
                    sinkhorn_into_with_mutual_best(&problem, &opts, Vec::new(), threshold).unwrap();
                assert_eq!(matches, mutual_best_augmented(&out.plan, m, n, threshold));
            }
        }
    }

    #[test]
    fn non_finite_scores_are_refused_as_by_the_plain_call() {
        let mut s = vec![0.5_f32; 12];
        s[7] = f32::NAN;
        let problem = SinkhornProblem::new(&s, 3, 4, 0.0);
        let opts = SinkhornOptions::fixed(5);
        let fused = sinkhorn_into_with_mutual_best(&problem, &opts, Vec::new(), 0.0).unwrap_err();
        let plain = sinkhorn_into(&problem, &opts, Vec::new()).unwrap_err();
        assert_eq!(fused.to_string(), plain.to_string());
    }
}

mod stability {
    use super::*;

    /// Column sums of the plan (exact after every iteration).
    fn column_error<T: SinkhornScalar>(out: &SinkhornOutput<T>) -> f64 {
        let (_, cols) = sums(out);
        let target = |j: usize| if j < out.cols { 1.0 } else { out.rows as f64 };
        (0..=out.cols)
            .map(|j| ((cols[j] - target(j)) / target(j)).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn random_scores_of_magnitude_1e4_stay_finite_and_match_the_reference() {
        // At this magnitude Sinkhorn needs very many iterations; what matters is that the
        // iterates stay finite and the fast path tracks the reference.
        let mut rng = ChaCha8Rng::seed_from_u64(30);
        let (m, n) = (12, 9);
        let s = random_scores(&mut rng, m, n, 1e4);
        for alpha in [0.0, 1e4, -1e4] {
            let problem = SinkhornProblem::new(&s, m, n, alpha);
            let opts = SinkhornOptions::fixed(300);
            let fast = sinkhorn(&problem, &opts).unwrap();
            let reference = sinkhorn_log(&problem, &opts).unwrap();
            for out in [&fast, &reference] {
                assert!(out.plan.iter().all(|p| p.is_finite() && *p >= 0.0));
                assert!(out.marginal_error.is_finite());
                assert!(
                    column_error(out) < 1e-12,
                    "alpha {alpha}: {}",
                    column_error(out)
                );
            }
            let d = max_abs_diff(&fast.plan, &reference.plan);
            assert!(d < 1e-9, "alpha {alpha}: fast and reference differ by {d}");
        }
    }

    #[test]
    fn planted_assignment_at_magnitude_1e4_is_recovered() {
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let (m, n) = (10, 12);
        let mut s: Vec<f64> = random_scores(&mut rng, m, n, 1e4)
            .iter()
            .map(|x| -x.abs())
            .collect();
        for i in 0..m {
            s[i * n + (i + 3) % n] = 2.5e4;
        }
        let problem = SinkhornProblem::new(&s, m, n, 1.2e4);
        let opts = SinkhornOptions::fixed(200);
        let fast = sinkhorn(&problem, &opts).unwrap();
        let reference = sinkhorn_log(&problem, &opts).unwrap();
        assert!(max_abs_diff(&fast.plan, &reference.plan) < 1e-9);
        for i in 0..m {
            let best = (0..=n)
                .max_by(|&a, &b| fast.at(i, a).total_cmp(&fast.at(i, b)))
                .unwrap();
            assert_eq!(best, (i + 3) % n);
            assert!(fast.at(i, best) > 0.9);
        }
    }

    #[test]
    fn large_scores_in_f32() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (m, n) = (20, 25);
        let s: Vec<f32> = random_scores(&mut rng, m, n, 1e4)
            .iter()
            .map(|x| *x as f32)
            .collect();
        let problem = SinkhornProblem::new(&s, m, n, 0.0_f32);
        let opts = SinkhornOptions::fixed(200);
        let fast = sinkhorn(&problem, &opts).unwrap();
        let reference = sinkhorn_log(&problem, &opts).unwrap();
        assert!(fast.plan.iter().all(|p| p.is_finite() && *p >= 0.0));
        assert!(column_error(&fast) < 1e-5, "{}", column_error(&fast));
        // Both are exact per iteration up to f32 rounding of duals of size ~1e4.
        let d = fast
            .plan
            .iter()
            .zip(&reference.plan)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(d < 1e-2, "fast and reference differ by {d}");
    }

    #[test]
    fn moderate_scores_that_overflow_a_naive_kernel() {
        // exp(800) overflows f64: the plan must still match the reference.
        // Convergence is sublinear here (kernel ratios of e^-800), but the iterates must
        // stay finite and agree.
        let s = [800.0, 0.0, 0.0, 0.0, 790.0, -800.0];
        let problem = SinkhornProblem::new(&s, 2, 3, 0.0);
        let opts = SinkhornOptions::fixed(500);
        let fast = sinkhorn(&problem, &opts).unwrap();
        let reference = sinkhorn_log(&problem, &opts).unwrap();
        assert!(max_abs_diff(&fast.plan, &reference.plan) < 1e-10);
        assert!(fast.at(0, 0) > 0.99 && fast.at(1, 1) > 0.99 && fast.at(2, 2) > 0.99);
    }
}

mod validation {
    use super::*;

    fn both(problem: &SinkhornProblem<'_, f64>, opts: &SinkhornOptions) -> [MatchingError; 2] {
        [
            sinkhorn(problem, opts).unwrap_err(),
            sinkhorn_log(problem, opts).unwrap_err(),
        ]
    }

    #[test]
    fn non_finite_scores_are_rejected() {
        let opts = SinkhornOptions::default();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let s = [0.0, 1.0, bad, 2.0];
            for e in both(&SinkhornProblem::new(&s, 2, 2, 0.0), &opts) {
                assert_eq!(
                    e,
                    MatchingError::NonFinite {
                        what: "sinkhorn scores",
                        index: 2
                    }
                );
            }
        }
        let s = [0.0; 4];
        for e in both(&SinkhornProblem::new(&s, 2, 2, f64::NAN), &opts) {
            assert!(matches!(
                e,
                MatchingError::NonFinite {
                    what: "sinkhorn dustbin score",
                    ..
                }
            ));
        }
    }

    #[test]
    fn empty_and_mismatched_shapes_are_rejected() {
        let opts = SinkhornOptions::default();
        for e in both(&SinkhornProblem::new(&[], 0, 3, 0.0), &opts) {
            assert!(matches!(e, MatchingError::Empty { .. }));
        }
        for e in both(&SinkhornProblem::new(&[0.0; 5], 2, 3, 0.0), &opts) {
            assert!(matches!(
                e,
                MatchingError::ShapeMismatch {
                    what: "sinkhorn scores",
                    ..
                }
            ));
        }
        let s = [0.0; 6];
        let a = [1.0; 2];
        let b = [1.0; 4];
        for e in both(
            &SinkhornProblem::new(&s, 2, 3, 0.0).with_marginals(&a, &b),
            &opts,
        ) {
            assert!(matches!(
                e,
                MatchingError::ShapeMismatch {
                    what: "sinkhorn row marginal",
                    ..
                }
            ));
        }
    }

    #[test]
    fn bad_marginals_are_rejected() {
        let opts = SinkhornOptions::default();
        let s = [0.0; 4];
        let good = [1.0, 1.0, 2.0];
        let zero = [1.0, 0.0, 3.0];
        for e in both(
            &SinkhornProblem::new(&s, 2, 2, 0.0).with_marginals(&zero, &good),
            &opts,
        ) {
            assert_eq!(
                e,
                MatchingError::NonPositive {
                    what: "sinkhorn row marginal",
                    index: 1,
                    value: 0.0
                }
            );
        }
        let negative = [1.0, 1.0, -2.0];
        for e in both(
            &SinkhornProblem::new(&s, 2, 2, 0.0).with_marginals(&good, &negative),
            &opts,
        ) {
            assert!(matches!(
                e,
                MatchingError::NonPositive {
                    what: "sinkhorn column marginal",
                    index: 2,
                    ..
                }
            ));
        }
        let heavier = [1.0, 1.0, 2.5];
        for e in both(
            &SinkhornProblem::new(&s, 2, 2, 0.0).with_marginals(&good, &heavier),
            &opts,
        ) {
            assert_eq!(
                e,
                MatchingError::MarginalMassMismatch {
                    rows: 4.0,
                    cols: 4.5
                }
            );
        }
        let nan = [1.0, f64::NAN, 2.0];
        for e in both(
            &SinkhornProblem::new(&s, 2, 2, 0.0).with_marginals(&good, &nan),
            &opts,
        ) {
            assert!(matches!(
                e,
                MatchingError::NonFinite {
                    what: "sinkhorn column marginal",
                    index: 1
                }
            ));
        }
    }

    #[test]
    fn bad_options_are_rejected() {
        let s = [0.0; 4];
        let p = SinkhornProblem::new(&s, 2, 2, 0.0);
        for opts in [
            SinkhornOptions::fixed(0),
            SinkhornOptions::to_tolerance(-1.0, 10),
            SinkhornOptions::to_tolerance(f64::NAN, 10),
        ] {
            for e in both(&p, &opts) {
                assert!(matches!(e, MatchingError::InvalidParameter { .. }));
            }
        }
    }

    #[test]
    fn batch_reports_each_problem_separately() {
        let good = [0.0; 4];
        let bad = [f64::NAN; 4];
        let problems = [
            SinkhornProblem::new(&good, 2, 2, 0.0),
            SinkhornProblem::new(&bad, 2, 2, 0.0),
        ];
        let out = sinkhorn_batch(&problems, &SinkhornOptions::default());
        assert!(out[0].is_ok());
        assert!(matches!(out[1], Err(MatchingError::NonFinite { .. })));
    }
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn fast_tracks_reference_and_columns_hold(
            m in 1usize..14,
            n in 1usize..14,
            seed in any::<u64>(),
            scale in 0.1f64..50.0,
            alpha in -5.0f64..5.0,
            iters in 1usize..60,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let s = random_scores(&mut rng, m, n, scale);
            let problem = SinkhornProblem::new(&s, m, n, alpha);
            let opts = SinkhornOptions::fixed(iters);
            let fast = sinkhorn(&problem, &opts).unwrap();
            let reference = sinkhorn_log(&problem, &opts).unwrap();
            prop_assert_eq!(fast.iterations, iters);
            prop_assert!(max_abs_diff(&fast.plan, &reference.plan) < 1e-9);
            let (_, cols) = sums(&fast);
            for j in 0..n {
                prop_assert!((cols[j] - 1.0).abs() < 1e-9);
            }
            prop_assert!((cols[n] - m as f64).abs() < 1e-9 * m as f64);
        }
    }
}
