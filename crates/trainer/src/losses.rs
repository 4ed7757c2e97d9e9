//! The paper's losses as libtorch ops: the weighted 3D registration loss, the weights
//! of its per-iteration sequence, and the cycle-consistency (orthogonality +
//! bijectivity) loss of anchor learning, exact or as an unbiased stochastic estimate.

use tch::{Device, Kind, Tensor};

/// The registration loss of one pair (paper, Supervision):
///
/// ```text
/// L_reg(i, j) = sum_(r,s) w_rs |x_s - T_ij(x_r)|^2,    T_ij(x) = R x + t
/// ```
///
/// `source` (`[N, 3]`) holds the points `x_r` of frame `i`, `target` (`[N, 3]`) their
/// correspondences `x_s` in frame `j`, `weights` (`[N]`) the `w_rs`; `rotation` (`[3, 3]`)
/// and `translation` (`[3]`) are `T_ij`, which maps camera-`i` points into camera `j`.
pub fn registration_loss(
    source: &Tensor,
    target: &Tensor,
    weights: &Tensor,
    rotation: &Tensor,
    translation: &Tensor,
) -> Tensor {
    let moved = source.matmul(&rotation.transpose(0, 1)) + translation.unsqueeze(0);
    let squared = (target - moved)
        .square()
        .sum_dim_intlist(1, false, Kind::Double);
    (weights.to_kind(Kind::Double) * squared).sum(Kind::Double)
}

/// The weight of inner iteration `t` (0-based) of `count`: `decay^(count - 1 - t)`, so
/// the last iteration weighs 1 (as RAFT and DROID-SLAM weight their sequences).
pub fn sequence_weight(t: usize, count: usize, decay: f64) -> f64 {
    decay.powi((count - 1 - t.min(count - 1)) as i32)
}

/// How the Frobenius norms of the cycle-consistency loss are evaluated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CycleEstimate {
    /// The paper's loss exactly: `|A|_F` with the matrix products formed.
    Exact,
    /// An unbiased estimate of the squared norm `|A|_F^2 = E_z |A z|^2` with `probes`
    /// Rademacher vectors `z`; `A z` is evaluated right to left, so no `n x n` product
    /// is formed and the cost is `O(probes * m * n)`.
    Stochastic {
        /// Number of probe vectors.
        probes: i64,
    },
}

/// The cycle-consistency loss of the pair `(i, j)` (paper, Cycle Consistency Loss):
///
/// ```text
/// L_orth = |S_ij S_ij^T - I|_F + |S_ij^T S_ij - I|_F
/// L_bij  = |S_ij S_ji - I|_F + |S_ji S_ij - I|_F
/// ```
///
/// `s_ij` (`[m, n]`) and `s_ji` (`[n, m]`) are the soft matchings without their dustbin
/// row and column. Each term is divided by the norm of its identity (`|I_m|_F = sqrt(m)`),
/// so a term is 1 for an all-zero matching at any grid size and the loss does not grow
/// with the number of coarse cells. The stochastic estimate replaces each normalised
/// `|A|_F` by an unbiased estimate of the normalised `|A|_F^2 / m` (see [`CycleEstimate`]).
pub fn cycle_consistency_loss(s_ij: &Tensor, s_ji: &Tensor, estimate: CycleEstimate) -> Tensor {
    let (m, n) = (s_ij.size()[0], s_ij.size()[1]);
    let options = (s_ij.kind(), s_ij.device());
    match estimate {
        CycleEstimate::Exact => {
            let eye_m = Tensor::eye(m, options);
            let eye_n = Tensor::eye(n, options);
            let norm =
                |a: Tensor, dim: i64| a.square().sum(Kind::Double).sqrt() / (dim as f64).sqrt();
            norm(s_ij.matmul(&s_ij.transpose(0, 1)) - &eye_m, m)
                + norm(s_ij.transpose(0, 1).matmul(s_ij) - &eye_n, n)
                + norm(s_ij.matmul(s_ji) - &eye_m, m)
                + norm(s_ji.matmul(s_ij) - &eye_n, n)
        }
        CycleEstimate::Stochastic { probes } => stochastic_cycle_loss(s_ij, s_ji, probes),
    }
}

/// The stochastic estimate with its gradient formed in closed form. With `A = S_ij`
/// (`m x n`), `B = S_ji`, probes `z_m`, `z_n` and `c_m = 2 / (p m)`, `c_n = 2 / (p n)`:
///
/// ```text
/// R1 = A A^T z_m - z_m   dT1/dA = c_m (R1 (A^T z_m)^T + z_m (A^T R1)^T)
/// R2 = A^T A z_n - z_n   dT2/dA = c_n ((A z_n) R2^T + (A R2) z_n^T)
/// R3 = A B z_m - z_m     dT3/dA = c_m R3 (B z_m)^T,   dT3/dB = c_m (A^T R3) z_m^T
/// R4 = B A z_n - z_n     dT4/dB = c_n R4 (A z_n)^T,   dT4/dA = c_n (B^T R4) z_n^T
/// ```
///
/// Each gradient is a sum of rank-`p` products, formed as one `[m, 6p] x [6p, n]` (and
/// `[n, 2p] x [2p, m]`) product and attached by `value + <A, G_A> + <B, G_B> - (same,
/// detached)`. Autograd through the products would instead build about twenty dense
/// `m x n` intermediates in the backward pass, which at 256 px (4096 coarse cells) cost
/// seconds a step.
fn stochastic_cycle_loss(s_ij: &Tensor, s_ji: &Tensor, probes: i64) -> Tensor {
    let (m, n) = (s_ij.size()[0], s_ij.size()[1]);
    let z_m = rademacher(m, probes, s_ij.kind(), s_ij.device());
    let z_n = rademacher(n, probes, s_ij.kind(), s_ij.device());
    stochastic_cycle_loss_with_probes(s_ij, s_ji, &z_m, &z_n)
}

/// [`stochastic_cycle_loss`] with its probe matrices given (`z_m`: `[m, p]`, `z_n`:
/// `[n, p]`), so a test can hold them fixed while the generator is shared.
fn stochastic_cycle_loss_with_probes(
    s_ij: &Tensor,
    s_ji: &Tensor,
    z_m: &Tensor,
    z_n: &Tensor,
) -> Tensor {
    let (m, n) = (s_ij.size()[0], s_ij.size()[1]);
    let probes = z_m.size()[1];
    let (c_m, c_n) = (2.0 / (probes * m) as f64, 2.0 / (probes * n) as f64);
    if is_transpose_of(s_ji, s_ij) {
        return tied_stochastic_cycle_loss(s_ij, z_m, z_n, c_m, c_n);
    }
    let (value, g_ij, g_ji) = tch::no_grad(|| {
        // One contiguous copy each: the inner block of a plan is a strided view, and a
        // matrix product of a strided view copies it again every time.
        let (a, b) = (s_ij.detach().contiguous(), s_ji.detach().contiguous());
        let (at, bt) = (a.transpose(0, 1), b.transpose(0, 1));
        let at_zm = at.matmul(z_m);
        let a_zn = a.matmul(z_n);
        let b_zm = b.matmul(z_m);
        let r1 = a.matmul(&at_zm) - z_m;
        let r2 = at.matmul(&a_zn) - z_n;
        let r3 = a.matmul(&b_zm) - z_m;
        let r4 = b.matmul(&a_zn) - z_n;
        let mean_sq = |r: &Tensor, dim: i64| r.square().sum(Kind::Double) / (probes * dim) as f64;
        let value = mean_sq(&r1, m) + mean_sq(&r2, n) + mean_sq(&r3, m) + mean_sq(&r4, n);
        let left = Tensor::cat(
            &[
                &r1 * c_m,
                z_m * c_m,
                &a_zn * c_n,
                a.matmul(&r2) * c_n,
                &r3 * c_m,
                bt.matmul(&r4) * c_n,
            ],
            1,
        );
        let right = Tensor::cat(&[&at_zm, &at.matmul(&r1), &r2, z_n, &b_zm, z_n], 1);
        let g_ij = left.matmul(&right.transpose(0, 1));
        let left = Tensor::cat(&[at.matmul(&r3) * c_m, &r4 * c_n], 1);
        let right = Tensor::cat(&[z_m, &a_zn], 1);
        let g_ji = left.matmul(&right.transpose(0, 1));
        (value, g_ij, g_ji)
    });
    let surrogate = (s_ij * g_ij).sum(Kind::Double) + (s_ji * g_ji).sum(Kind::Double);
    value + &surrogate - surrogate.detach()
}

/// Whether `b` is `a.transpose(0, 1)`: the same storage with the strides swapped.
fn is_transpose_of(b: &Tensor, a: &Tensor) -> bool {
    let (sa, sb) = (a.size(), b.size());
    let (ta, tb) = (a.stride(), b.stride());
    sa.len() == 2
        && sb.len() == 2
        && sa[0] == sb[1]
        && sa[1] == sb[0]
        && ta[0] == tb[1]
        && ta[1] == tb[0]
        && a.data_ptr() == b.data_ptr()
}

/// The stochastic loss when `S_ji = S_ij^T`, as the trainer calls it for the coarse plans
/// of `i < j`: then `T3 = T1` and `T4 = T2` with the same probes, so the loss is
/// `2 (T1 + T2)` and its gradient `2 (dT1/dA + dT2/dA)`, formed with half the passes over
/// `A` of the general case.
fn tied_stochastic_cycle_loss(
    s_ij: &Tensor,
    z_m: &Tensor,
    z_n: &Tensor,
    c_m: f64,
    c_n: f64,
) -> Tensor {
    let probes = z_m.size()[1];
    let (m, n) = (s_ij.size()[0], s_ij.size()[1]);
    let (value, g_ij) = tch::no_grad(|| {
        let a = s_ij.detach().contiguous();
        let at = a.transpose(0, 1);
        let at_zm = at.matmul(z_m);
        let a_zn = a.matmul(z_n);
        let r1 = a.matmul(&at_zm) - z_m;
        let r2 = at.matmul(&a_zn) - z_n;
        let mean_sq = |r: &Tensor, dim: i64| r.square().sum(Kind::Double) / (probes * dim) as f64;
        let value = (mean_sq(&r1, m) + mean_sq(&r2, n)) * 2.0;
        let left = Tensor::cat(
            &[
                &r1 * (2.0 * c_m),
                z_m * (2.0 * c_m),
                &a_zn * (2.0 * c_n),
                a.matmul(&r2) * (2.0 * c_n),
            ],
            1,
        );
        let right = Tensor::cat(&[&at_zm, &at.matmul(&r1), &r2, z_n], 1);
        (value, left.matmul(&right.transpose(0, 1)))
    });
    let surrogate = (s_ij * g_ij).sum(Kind::Double);
    value + &surrogate - surrogate.detach()
}

/// The exact squared-norm version of [`cycle_consistency_loss`] (each term divided by
/// `|I|_F^2`), the expectation of its stochastic estimate.
pub fn cycle_consistency_loss_squared(s_ij: &Tensor, s_ji: &Tensor) -> Tensor {
    let (m, n) = (s_ij.size()[0], s_ij.size()[1]);
    let options = (s_ij.kind(), s_ij.device());
    let sq = |a: Tensor, dim: i64| a.square().sum(Kind::Double) / dim as f64;
    sq(
        s_ij.matmul(&s_ij.transpose(0, 1)) - Tensor::eye(m, options),
        m,
    ) + sq(
        s_ij.transpose(0, 1).matmul(s_ij) - Tensor::eye(n, options),
        n,
    ) + sq(s_ij.matmul(s_ji) - Tensor::eye(m, options), m)
        + sq(s_ji.matmul(s_ij) - Tensor::eye(n, options), n)
}

/// A `[rows, cols]` matrix of independent +-1 entries (from libtorch's seeded generator).
fn rademacher(rows: i64, cols: i64, kind: Kind, device: Device) -> Tensor {
    Tensor::randint(2, [rows, cols], (Kind::Int64, device)).to_kind(kind) * 2.0 - 1.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn options() -> (Kind, Device) {
        (Kind::Double, Device::Cpu)
    }

    fn rotation_z(angle: f64) -> Tensor {
        let (c, s) = (angle.cos(), angle.sin());
        Tensor::from_slice(&[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]).view([3, 3])
    }

    #[test]
    fn registration_loss_vanishes_under_the_true_motion_and_is_weighted() {
        tch::manual_seed(1);
        let source = Tensor::randn([20, 3], options());
        let rotation = rotation_z(0.3);
        let translation = Tensor::from_slice(&[0.1f64, -0.2, 0.3]);
        let target = source.matmul(&rotation.transpose(0, 1)) + translation.unsqueeze(0);
        let weights = Tensor::rand([20], options());
        let loss = registration_loss(&source, &target, &weights, &rotation, &translation);
        assert_relative_eq!(loss.double_value(&[]), 0.0, epsilon = 1e-20);

        // Shift the translation by d: every residual is -d, so the loss is sum(w) |d|^2.
        let shifted = &translation + Tensor::from_slice(&[0.0f64, 0.0, 0.5]);
        let loss = registration_loss(&source, &target, &weights, &rotation, &shifted);
        assert_relative_eq!(
            loss.double_value(&[]),
            0.25 * weights.sum(Kind::Double).double_value(&[]),
            epsilon = 1e-12
        );
    }

    #[test]
    fn sequence_weights_grow_to_one_at_the_last_iteration() {
        let w: Vec<f64> = (0..4).map(|t| sequence_weight(t, 4, 0.8)).collect();
        assert_relative_eq!(w[3], 1.0);
        assert_relative_eq!(w[0], 0.8f64.powi(3));
        assert!(w.windows(2).all(|p| p[0] < p[1]));
    }

    #[test]
    fn cycle_loss_vanishes_on_permutations_and_not_on_soft_matchings() {
        let perm =
            Tensor::eye(5, options()).index_select(0, &Tensor::from_slice(&[2i64, 0, 4, 1, 3]));
        let loss = cycle_consistency_loss(&perm, &perm.transpose(0, 1), CycleEstimate::Exact);
        assert_relative_eq!(loss.double_value(&[]), 0.0, epsilon = 1e-12);

        tch::manual_seed(2);
        let soft = Tensor::rand([5, 5], options()).softmax(1, Kind::Double);
        let loss = cycle_consistency_loss(&soft, &soft.transpose(0, 1), CycleEstimate::Exact);
        assert!(loss.double_value(&[]) > 0.1);
    }

    #[test]
    fn each_term_of_an_empty_matching_weighs_one_at_any_size() {
        for n in [4, 64] {
            let zero = Tensor::zeros([n, n], options());
            let exact = cycle_consistency_loss(&zero, &zero, CycleEstimate::Exact);
            assert_relative_eq!(exact.double_value(&[]), 4.0, epsilon = 1e-12);
            let squared = cycle_consistency_loss_squared(&zero, &zero);
            assert_relative_eq!(squared.double_value(&[]), 4.0, epsilon = 1e-12);
        }
    }

    #[test]
    fn the_stochastic_estimate_is_unbiased_for_the_squared_loss() {
        tch::manual_seed(3);
        let s_ij = Tensor::rand([12, 9], options()).softmax(1, Kind::Double);
        let s_ji = Tensor::rand([9, 12], options()).softmax(1, Kind::Double);
        let exact = cycle_consistency_loss_squared(&s_ij, &s_ji).double_value(&[]);
        let trials = 400;
        let mean: f64 = (0..trials)
            .map(|_| {
                cycle_consistency_loss(&s_ij, &s_ji, CycleEstimate::Stochastic { probes: 4 })
                    .double_value(&[])
            })
            .sum::<f64>()
            / trials as f64;
        assert_relative_eq!(mean, exact, max_relative = 0.05);
    }

    /// The stochastic loss as autograd of its matrix products: the reference of the
    /// closed-form gradient.
    fn stochastic_by_autograd(s_ij: &Tensor, s_ji: &Tensor, z_m: &Tensor, z_n: &Tensor) -> Tensor {
        let (m, n) = (s_ij.size()[0], s_ij.size()[1]);
        let probes = z_m.size()[1];
        let mean_sq = |az: Tensor, dim: i64| az.square().sum(Kind::Double) / (probes * dim) as f64;
        mean_sq(s_ij.matmul(&s_ij.transpose(0, 1).matmul(z_m)) - z_m, m)
            + mean_sq(s_ij.transpose(0, 1).matmul(&s_ij.matmul(z_n)) - z_n, n)
            + mean_sq(s_ij.matmul(&s_ji.matmul(z_m)) - z_m, m)
            + mean_sq(s_ji.matmul(&s_ij.matmul(z_n)) - z_n, n)
    }

    #[test]
    fn the_closed_form_stochastic_gradient_equals_autograd() {
        for (m, n, tied) in [(7, 5, false), (6, 6, true), (13, 9, true)] {
            let a = Tensor::rand([m, n], options()).set_requires_grad(true);
            let b_own = Tensor::rand([n, m], options()).set_requires_grad(true);
            let b = if tied {
                a.transpose(0, 1)
            } else {
                b_own.shallow_clone()
            };
            // The tied inputs take the shortcut of `tied_stochastic_cycle_loss`.
            assert_eq!(is_transpose_of(&b, &a), tied);
            // The probes are drawn once and passed to both: libtorch's generator is
            // shared with the tests running beside this one.
            let z_m = rademacher(m, 4, Kind::Double, Device::Cpu);
            let z_n = rademacher(n, 4, Kind::Double, Device::Cpu);
            let fast = stochastic_cycle_loss_with_probes(&a, &b, &z_m, &z_n);
            let reference = stochastic_by_autograd(&a, &b, &z_m, &z_n);
            assert_relative_eq!(
                fast.double_value(&[]),
                reference.double_value(&[]),
                max_relative = 1e-12
            );
            let inputs: Vec<&Tensor> = if tied { vec![&a] } else { vec![&a, &b_own] };
            let g_fast = Tensor::run_backward(&[&fast], &inputs, false, false);
            let g_ref = Tensor::run_backward(&[&reference], &inputs, false, false);
            for (k, (x, y)) in g_fast.iter().zip(&g_ref).enumerate() {
                let diff = (x - y).abs().max().double_value(&[]);
                let scale = y.abs().max().double_value(&[]);
                assert!(
                    diff <= 1e-12 * scale.max(1.0),
                    "{m}x{n} tied {tied} input {k}: {diff}"
                );
            }
        }
    }

    #[test]
    fn cycle_loss_gradients_reach_both_matchings() {
        tch::manual_seed(4);
        let s_ij = Tensor::rand([6, 6], options()).set_requires_grad(true);
        let s_ji = Tensor::rand([6, 6], options()).set_requires_grad(true);
        for estimate in [
            CycleEstimate::Exact,
            CycleEstimate::Stochastic { probes: 2 },
        ] {
            let loss = cycle_consistency_loss(&s_ij, &s_ji, estimate);
            let grads = Tensor::run_backward(&[&loss], &[&s_ij, &s_ji], false, false);
            for g in grads {
                assert!(g.abs().sum(Kind::Double).double_value(&[]) > 0.0);
            }
        }
    }
}
