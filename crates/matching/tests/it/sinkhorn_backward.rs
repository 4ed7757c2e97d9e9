//! Backward Sinkhorn: the implicit vector-Jacobian product against central finite
//! differences and against reverse-mode differentiation of the unrolled log-domain
//! iterations, over a set of example problems; solver and gradient-convention agreement;
//! input validation.

use anchorreg_matching::MatchingError;
use anchorreg_matching::sinkhorn::{
    BackwardOptions, BackwardSolver, PlanGradient, SinkhornOptions, SinkhornOutput,
    SinkhornProblem, sinkhorn, sinkhorn_backward, sinkhorn_log,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One example: scores, shape, dustbin score, optional custom marginals.
struct Example {
    name: &'static str,
    m: usize,
    n: usize,
    scores: Vec<f64>,
    alpha: f64,
    marginals: Option<(Vec<f64>, Vec<f64>)>,
}

impl Example {
    fn problem(&self) -> SinkhornProblem<'_, f64> {
        let p = SinkhornProblem::new(&self.scores, self.m, self.n, self.alpha);
        match &self.marginals {
            Some((a, b)) => p.with_marginals(a, b),
            None => p,
        }
    }
}

fn examples() -> Vec<Example> {
    let mut rng = ChaCha8Rng::seed_from_u64(40);
    let mut rand = |k: usize, s: f64| -> Vec<f64> {
        (0..k).map(|_| s * rng.random_range(-1.0..1.0)).collect()
    };
    let mut planted = rand(6 * 6, 0.5);
    for k in 0..4 {
        planted[k * 6 + k] += 3.0;
    }
    let a = vec![0.5, 1.5, 1.0, 0.8, 1.2];
    let b = vec![1.0, 2.0, 1.0, 1.0];
    vec![
        Example {
            name: "near-uniform",
            m: 4,
            n: 5,
            scores: rand(20, 0.1),
            alpha: 0.0,
            marginals: None,
        },
        Example {
            name: "random",
            m: 5,
            n: 3,
            scores: rand(15, 1.5),
            alpha: 0.4,
            marginals: None,
        },
        Example {
            name: "planted matches",
            m: 6,
            n: 6,
            scores: planted,
            alpha: 1.0,
            marginals: None,
        },
        Example {
            name: "mostly dustbin",
            m: 3,
            n: 4,
            scores: rand(12, 1.0).iter().map(|x| x - 3.0).collect(),
            alpha: 0.0,
            marginals: None,
        },
        Example {
            name: "single row",
            m: 1,
            n: 4,
            scores: rand(4, 1.0),
            alpha: -0.3,
            marginals: None,
        },
        Example {
            name: "custom marginals",
            m: 4,
            n: 3,
            scores: rand(12, 1.0),
            alpha: 0.2,
            marginals: Some((a, b)),
        },
    ]
}

fn converged(ex: &Example) -> SinkhornOutput<f64> {
    let out = sinkhorn_log(
        &ex.problem(),
        &SinkhornOptions::to_tolerance(1e-14, 100_000),
    )
    .unwrap();
    assert!(
        out.converged,
        "{}: forward did not converge ({})",
        ex.name, out.marginal_error
    );
    out
}

fn weights(seed: u64, len: usize) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// `L = <W, P>` over the augmented plan.
fn loss(ex: &Example, scores: &[f64], alpha: f64, w: &[f64]) -> f64 {
    let mut p = SinkhornProblem::new(scores, ex.m, ex.n, alpha);
    p.marginals = ex.problem().marginals;
    let out = sinkhorn_log(&p, &SinkhornOptions::to_tolerance(1e-15, 100_000)).unwrap();
    out.plan.iter().zip(w).map(|(a, b)| a * b).sum()
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den.max(1e-300)).sqrt()
}

/// Gradient as one vector: scores then the dustbin score.
fn flat(scores: &[f64], dustbin: f64) -> Vec<f64> {
    scores.iter().copied().chain([dustbin]).collect()
}

/// Reverse-mode differentiation of `iters` log-domain iterations of `L = <W, P>`, written out
/// by hand: returns `(dL/dS, dL/dalpha)`.
fn unrolled_gradient(ex: &Example, w: &[f64], iters: usize) -> (Vec<f64>, f64) {
    let (m, n) = (ex.m, ex.n);
    let (r, c) = (m + 1, n + 1);
    let (a, b) = match &ex.marginals {
        Some((a, b)) => (a.clone(), b.clone()),
        None => {
            let mut a = vec![1.0; r];
            a[m] = n as f64;
            let mut b = vec![1.0; c];
            b[n] = m as f64;
            (a, b)
        }
    };
    let z: Vec<f64> = (0..r * c)
        .map(|k| {
            let (i, j) = (k / c, k % c);
            if i < m && j < n {
                ex.scores[i * n + j]
            } else {
                ex.alpha
            }
        })
        .collect();
    let lse = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let mx = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        mx + v.iter().map(|x| (x - mx).exp()).sum::<f64>().ln()
    };
    // Forward, keeping every iterate: fs[k], gs[k] after iteration k (gs[0] = 0).
    let mut fs = vec![vec![0.0; r]];
    let mut gs = vec![vec![0.0; c]];
    for k in 1..=iters {
        let g = &gs[k - 1];
        let f: Vec<f64> = (0..r)
            .map(|i| a[i].ln() - lse(&mut (0..c).map(|j| z[i * c + j] + g[j])))
            .collect();
        let g: Vec<f64> = (0..c)
            .map(|j| b[j].ln() - lse(&mut (0..r).map(|i| z[i * c + j] + f[i])))
            .collect();
        fs.push(f);
        gs.push(g);
    }
    let (f, g) = (&fs[iters], &gs[iters]);
    let p = |i: usize, j: usize, f: &[f64], g: &[f64]| (z[i * c + j] + f[i] + g[j]).exp();
    // Backward.
    let mut bar_z = vec![0.0; r * c];
    let mut bar_f = vec![0.0; r];
    let mut bar_g = vec![0.0; c];
    for i in 0..r {
        for j in 0..c {
            let q = w[i * c + j] * p(i, j, f, g);
            bar_z[i * c + j] += q;
            bar_f[i] += q;
            bar_g[j] += q;
        }
    }
    for k in (1..=iters).rev() {
        let (f, g, g_prev) = (&fs[k], &gs[k], &gs[k - 1]);
        // g_j = log b_j - lse_i(z_ij + f_i): weights P^k_ij / b_j.
        for i in 0..r {
            for j in 0..c {
                let pi = p(i, j, f, g) / b[j];
                bar_z[i * c + j] -= bar_g[j] * pi;
                bar_f[i] -= bar_g[j] * pi;
            }
        }
        // f_i = log a_i - lse_j(z_ij + g_prev_j): weights exp(z + f + g_prev) / a_i.
        let mut next_bar_g = vec![0.0; c];
        for i in 0..r {
            for j in 0..c {
                let pi = p(i, j, f, g_prev) / a[i];
                bar_z[i * c + j] -= bar_f[i] * pi;
                next_bar_g[j] -= bar_f[i] * pi;
            }
        }
        bar_f.fill(0.0);
        bar_g = next_bar_g;
    }
    let mut ds = vec![0.0; m * n];
    let mut dalpha = 0.0;
    for i in 0..r {
        for j in 0..c {
            if i < m && j < n {
                ds[i * n + j] = bar_z[i * c + j];
            } else {
                dalpha += bar_z[i * c + j];
            }
        }
    }
    (ds, dalpha)
}

mod implicit_gradient {
    use super::*;

    #[test]
    fn matches_central_finite_differences() {
        for (e, ex) in examples().iter().enumerate() {
            let fwd = converged(ex);
            let w = weights(100 + e as u64, fwd.plan.len());
            let grad = sinkhorn_backward(
                &fwd,
                PlanGradient::Augmented(&w),
                &BackwardOptions::default(),
            )
            .unwrap();
            let h = 1e-5;
            let mut fd = Vec::new();
            for k in 0..ex.scores.len() {
                let (mut sp, mut sm) = (ex.scores.clone(), ex.scores.clone());
                sp[k] += h;
                sm[k] -= h;
                fd.push((loss(ex, &sp, ex.alpha, &w) - loss(ex, &sm, ex.alpha, &w)) / (2.0 * h));
            }
            let fd_alpha = (loss(ex, &ex.scores, ex.alpha + h, &w)
                - loss(ex, &ex.scores, ex.alpha - h, &w))
                / (2.0 * h);
            let err = rel_err(&flat(&grad.scores, grad.dustbin), &flat(&fd, fd_alpha));
            assert!(
                err < 1e-6,
                "{}: relative error {err} against finite differences",
                ex.name
            );
        }
    }

    #[test]
    fn matches_unrolled_reverse_mode_at_convergence() {
        for (e, ex) in examples().iter().enumerate() {
            let fwd = converged(ex);
            let w = weights(200 + e as u64, fwd.plan.len());
            let grad = sinkhorn_backward(
                &fwd,
                PlanGradient::Augmented(&w),
                &BackwardOptions::default(),
            )
            .unwrap();
            let (ds, da) = unrolled_gradient(ex, &w, fwd.iterations.max(1) + 200);
            let err = rel_err(&flat(&grad.scores, grad.dustbin), &flat(&ds, da));
            assert!(
                err < 1e-7,
                "{}: relative error {err} against the unrolled gradient",
                ex.name
            );
        }
    }

    #[test]
    fn unrolled_gradient_approaches_the_implicit_one() {
        // A few unrolled iterations differ; more iterations converge to the implicit VJP.
        let ex = &examples()[2];
        let fwd = converged(ex);
        let w = weights(300, fwd.plan.len());
        let grad = sinkhorn_backward(
            &fwd,
            PlanGradient::Augmented(&w),
            &BackwardOptions::default(),
        )
        .unwrap();
        let implicit = flat(&grad.scores, grad.dustbin);
        let errs: Vec<f64> = [2, 10, 400]
            .iter()
            .map(|&k| {
                let (ds, da) = unrolled_gradient(ex, &w, k);
                rel_err(&flat(&ds, da), &implicit)
            })
            .collect();
        assert!(
            errs[0] > errs[1] && errs[1] > errs[2] && errs[2] < 1e-7,
            "{errs:?}"
        );
    }

    #[test]
    fn fast_forward_gives_the_same_gradient() {
        let ex = &examples()[1];
        let opts = SinkhornOptions::to_tolerance(1e-13, 10_000);
        let a = sinkhorn(&ex.problem(), &opts).unwrap();
        let b = sinkhorn_log(&ex.problem(), &opts).unwrap();
        let w = weights(400, a.plan.len());
        let bo = BackwardOptions::default();
        let ga = sinkhorn_backward(&a, PlanGradient::Augmented(&w), &bo).unwrap();
        let gb = sinkhorn_backward(&b, PlanGradient::Augmented(&w), &bo).unwrap();
        assert!(rel_err(&flat(&ga.scores, ga.dustbin), &flat(&gb.scores, gb.dustbin)) < 1e-10);
    }
}

mod solvers_and_conventions {
    use super::*;

    fn medium(seed: u64, m: usize, n: usize) -> (Vec<f64>, SinkhornOutput<f64>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let s: Vec<f64> = (0..m * n)
            .map(|_| 2.0 * rng.random_range(-1.0..1.0))
            .collect();
        let fwd = sinkhorn(
            &SinkhornProblem::new(&s, m, n, 0.5),
            &SinkhornOptions::to_tolerance(1e-12, 10_000),
        )
        .unwrap();
        let w = weights(seed + 1, fwd.plan.len());
        (s, fwd, w)
    }

    #[test]
    fn dense_and_conjugate_gradient_agree() {
        for &(m, n) in &[(30, 20), (20, 45), (300, 290)] {
            let (_, fwd, w) = medium(500 + m as u64, m, n);
            let solve = |solver| {
                let o = BackwardOptions {
                    solver,
                    ..BackwardOptions::default()
                };
                sinkhorn_backward(&fwd, PlanGradient::Augmented(&w), &o).unwrap()
            };
            let dense = solve(BackwardSolver::Dense);
            let cg = solve(BackwardSolver::ConjugateGradient);
            assert_eq!(dense.solver_iterations, 0);
            assert!(cg.solver_iterations > 0 && cg.residual <= 1e-10);
            let err = rel_err(
                &flat(&cg.scores, cg.dustbin),
                &flat(&dense.scores, dense.dustbin),
            );
            assert!(err < 1e-8, "{m}x{n}: {err}");
        }
    }

    #[test]
    fn gradient_conventions_agree() {
        let (m, n) = (7, 9);
        let (_, fwd, mut w) = medium(600, m, n);
        let c = n + 1;
        for i in 0..=m {
            for j in 0..=n {
                if i == m || j == n {
                    w[i * c + j] = 0.0;
                }
            }
        }
        let inner: Vec<f64> = (0..m).flat_map(|i| w[i * c..i * c + n].to_vec()).collect();
        let log_grad: Vec<f64> = w.iter().zip(&fwd.plan).map(|(a, p)| a * p).collect();
        let o = BackwardOptions::default();
        let ga = sinkhorn_backward(&fwd, PlanGradient::Augmented(&w), &o).unwrap();
        let gi = sinkhorn_backward(&fwd, PlanGradient::Inner(&inner), &o).unwrap();
        let gl = sinkhorn_backward(&fwd, PlanGradient::LogAugmented(&log_grad), &o).unwrap();
        let fa = flat(&ga.scores, ga.dustbin);
        assert!(rel_err(&flat(&gi.scores, gi.dustbin), &fa) < 1e-12);
        assert!(rel_err(&flat(&gl.scores, gl.dustbin), &fa) < 1e-12);
    }

    #[test]
    fn constant_gradient_on_the_plan_has_zero_effect() {
        // <1, P> is the total mass, fixed by the marginals: its gradient vanishes.
        let (_, fwd, w) = medium(700, 12, 8);
        let ones = vec![1.0; w.len()];
        let g = sinkhorn_backward(
            &fwd,
            PlanGradient::Augmented(&ones),
            &BackwardOptions::default(),
        )
        .unwrap();
        assert!(g.scores.iter().all(|x| x.abs() < 1e-9) && g.dustbin.abs() < 1e-9);
    }

    #[test]
    fn f32_gradient_is_close_to_f64() {
        let (m, n) = (20, 16);
        let (s, fwd, w) = medium(800, m, n);
        let s32: Vec<f32> = s.iter().map(|x| *x as f32).collect();
        let fwd32 = sinkhorn(
            &SinkhornProblem::new(&s32, m, n, 0.5_f32),
            &SinkhornOptions::to_tolerance(1e-6, 10_000),
        )
        .unwrap();
        let w32: Vec<f32> = w.iter().map(|x| *x as f32).collect();
        let o = BackwardOptions::default();
        let g64 = sinkhorn_backward(&fwd, PlanGradient::Augmented(&w), &o).unwrap();
        let g32 = sinkhorn_backward(&fwd32, PlanGradient::Augmented(&w32), &o).unwrap();
        let a: Vec<f64> = g32
            .scores
            .iter()
            .map(|x| *x as f64)
            .chain([g32.dustbin as f64])
            .collect();
        assert!(rel_err(&a, &flat(&g64.scores, g64.dustbin)) < 1e-4);
    }
}

mod validation {
    use super::*;

    #[test]
    fn bad_gradients_and_plans_are_rejected() {
        let s = [1.0, 0.0, 0.0, 1.0];
        let fwd = sinkhorn(
            &SinkhornProblem::new(&s, 2, 2, 0.0),
            &SinkhornOptions::default(),
        )
        .unwrap();
        let o = BackwardOptions::default();
        let short = [0.0; 8];
        assert!(matches!(
            sinkhorn_backward(&fwd, PlanGradient::Augmented(&short), &o),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            sinkhorn_backward(&fwd, PlanGradient::Inner(&short), &o),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        let mut nan = [0.0; 9];
        nan[4] = f64::NAN;
        assert_eq!(
            sinkhorn_backward(&fwd, PlanGradient::LogAugmented(&nan), &o).unwrap_err(),
            MatchingError::NonFinite {
                what: "log-plan gradient (augmented)",
                index: 4
            }
        );
        let mut broken = fwd.clone();
        broken.plan[3] = f64::INFINITY;
        assert!(matches!(
            sinkhorn_backward(&broken, PlanGradient::Augmented(&[0.0; 9]), &o),
            Err(MatchingError::NonFinite {
                what: "sinkhorn plan",
                index: 3
            })
        ));
        let bad_opts = BackwardOptions {
            tolerance: 0.0,
            ..o
        };
        assert!(matches!(
            sinkhorn_backward(&fwd, PlanGradient::Augmented(&[0.0; 9]), &bad_opts),
            Err(MatchingError::InvalidParameter { .. })
        ));
    }

    #[test]
    fn an_unreachable_tolerance_is_reported() {
        let mut rng = ChaCha8Rng::seed_from_u64(900);
        let s: Vec<f64> = (0..40 * 30).map(|_| rng.random_range(-3.0..3.0)).collect();
        let fwd = sinkhorn(
            &SinkhornProblem::new(&s, 40, 30, 0.0),
            &SinkhornOptions::default(),
        )
        .unwrap();
        let w = weights(901, fwd.plan.len());
        let o = BackwardOptions {
            solver: BackwardSolver::ConjugateGradient,
            tolerance: 1e-30,
            max_iterations: 3,
        };
        assert!(matches!(
            sinkhorn_backward(&fwd, PlanGradient::Augmented(&w), &o),
            Err(MatchingError::SolveFailed { iterations: 3, .. })
        ));
    }
}

mod batch {
    use super::*;
    use anchorreg_matching::sinkhorn::{sinkhorn_backward_batch, sinkhorn_batch};

    #[test]
    fn backward_batch_matches_single_calls() {
        let exs = examples();
        let problems: Vec<_> = exs.iter().map(|e| e.problem()).collect();
        let fwds: Vec<_> = sinkhorn_batch(&problems, &SinkhornOptions::to_tolerance(1e-12, 10_000))
            .into_iter()
            .map(|r| r.unwrap())
            .collect();
        let ws: Vec<Vec<f64>> = fwds
            .iter()
            .enumerate()
            .map(|(k, f)| weights(k as u64, f.plan.len()))
            .collect();
        let pairs: Vec<_> = fwds
            .iter()
            .zip(&ws)
            .map(|(f, w)| (f, PlanGradient::Augmented(w)))
            .collect();
        let o = BackwardOptions::default();
        for ((f, g), batched) in pairs.iter().zip(sinkhorn_backward_batch(&pairs, &o)) {
            assert_eq!(batched.unwrap(), sinkhorn_backward(f, *g, &o).unwrap());
        }
    }
}
