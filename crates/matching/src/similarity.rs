//! The score matrix of a coarse matching: scaled inner products of two descriptor sets,
//!
//! ```text
//! S_ij = scale * <a_i, b_j>,   i < m, j < n,
//! ```
//!
//! written row-major into a caller's buffer, ready for [`crate::sinkhorn::SinkhornProblem`].
//! Descriptors come channel-major (`d x m` and `d x n`, row-major: descriptor `i` is column
//! `i`), the layout of a `[D, h * w]` feature map. Blocks of rows of `S` run in parallel
//! with rayon, each a sequential faer product (as in [`crate::multimatch`]).

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::MatchingError;

/// Rows of `S` per parallel block.
const ROWS_PER_BLOCK: usize = 256;

/// `out = scale * A^T B` for channel-major `a` (`d x m`) and `b` (`d x n`); `out` is the
/// row-major `m x n` score matrix (resized to fit). Errors on slices of the wrong length.
///
/// ```
/// use anchorreg_matching::similarity::similarity_scores;
/// // Two 2-channel descriptors per side, channel-major.
/// let a = [1.0f32, 0.0, /* channel 1 */ 0.0, 1.0];
/// let b = [1.0f32, 0.5, /* channel 1 */ 1.0, 0.5];
/// let mut s = Vec::new();
/// similarity_scores(&a, &b, 2, 2, 2, 10.0, &mut s)?;
/// assert_eq!(s, [10.0, 5.0, 10.0, 5.0]);
/// # Ok::<(), anchorreg_matching::MatchingError>(())
/// ```
pub fn similarity_scores(
    a: &[f32],
    b: &[f32],
    d: usize,
    m: usize,
    n: usize,
    scale: f32,
    out: &mut Vec<f32>,
) -> Result<(), MatchingError> {
    for (what, slice, cols) in [("descriptors a", a, m), ("descriptors b", b, n)] {
        if slice.len() != d * cols {
            return Err(MatchingError::ShapeMismatch {
                what,
                expected: format!("{d} x {cols} = {} values", d * cols),
                got: format!("{} values", slice.len()),
            });
        }
    }
    // Every entry is overwritten below (`Accum::Replace`), so a buffer of the right size
    // keeps its contents instead of being zeroed (67 MB at 256 x 256 input).
    if out.len() != m * n {
        out.clear();
        out.resize(m * n, 0.0);
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    // faer's product runs about a fifth faster with the left factor's rows contiguous
    // (descriptor `i` of `a` as row `i`) than on the strided view `a^T` (4096 x 4096 x 128:
    // 27-31 against 33-39 ms on 2 cores); the transposed copy is `m x d`, 2 MB there.
    let a_rows = transposed(a, d, m);
    let a = MatRef::from_row_major_slice(&a_rows, m, d);
    let b = MatRef::from_row_major_slice(b, d, n);
    out.par_chunks_mut(ROWS_PER_BLOCK * n)
        .enumerate()
        .for_each(|(block, rows)| {
            let lo = block * ROWS_PER_BLOCK;
            let count = rows.len() / n;
            faer::linalg::matmul::matmul(
                MatMut::from_row_major_slice_mut(rows, count, n),
                Accum::Replace,
                a.subrows(lo, count),
                b,
                scale,
                Par::Seq,
            );
        });
    Ok(())
}

/// The row-major `cols x rows` transpose of the row-major `rows x cols` matrix `x`, a
/// square tile at a time through a buffer, so that every output row segment is written
/// contiguously: writing one entry per output row at a power-of-two stride (1024 x 1024)
/// keeps a set of cache lines half-written, and was five times slower.
pub(crate) fn transposed(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    const TILE: usize = 32;
    let mut out = vec![0.0f32; rows * cols];
    let mut tile = [0.0f32; TILE * TILE];
    for r0 in (0..rows).step_by(TILE) {
        let rn = (r0 + TILE).min(rows) - r0;
        for c0 in (0..cols).step_by(TILE) {
            let cn = (c0 + TILE).min(cols) - c0;
            for r in 0..rn {
                let source = &x[(r0 + r) * cols + c0..(r0 + r) * cols + c0 + cn];
                for (c, v) in source.iter().enumerate() {
                    tile[c * TILE + r] = *v;
                }
            }
            for c in 0..cn {
                let at = (c0 + c) * rows + r0;
                out[at..at + rn].copy_from_slice(&tile[c * TILE..c * TILE + rn]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn scores_match_the_definition_across_blocks() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        // m spans three row blocks, the last one partial.
        for (d, m, n) in [(3, 1, 1), (8, 2 * ROWS_PER_BLOCK + 7, 13), (5, 9, 300)] {
            let a: Vec<f32> = (0..d * m).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f32> = (0..d * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut s = Vec::new();
            similarity_scores(&a, &b, d, m, n, 2.5, &mut s).unwrap();
            assert_eq!(s.len(), m * n);
            for i in 0..m {
                for j in 0..n {
                    let dot: f32 = (0..d).map(|c| a[c * m + i] * b[c * n + j]).sum();
                    assert_relative_eq!(s[i * n + j], 2.5 * dot, epsilon = 1e-5);
                }
            }
        }
    }

    #[test]
    fn a_reused_buffer_is_overwritten_whatever_it_held() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let (d, m, n) = (4, ROWS_PER_BLOCK + 3, 9);
        let a: Vec<f32> = (0..d * m).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..d * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut fresh = Vec::new();
        similarity_scores(&a, &b, d, m, n, 3.0, &mut fresh).unwrap();
        let mut reused = vec![f32::NAN; m * n];
        similarity_scores(&a, &b, d, m, n, 3.0, &mut reused).unwrap();
        assert_eq!(fresh, reused);
    }

    #[test]
    fn empty_sides_give_an_empty_matrix_and_wrong_lengths_an_error() {
        let mut s = vec![1.0];
        similarity_scores(&[], &[1.0, 2.0], 2, 0, 1, 1.0, &mut s).unwrap();
        assert!(s.is_empty());
        match similarity_scores(&[1.0; 5], &[1.0; 4], 2, 3, 2, 1.0, &mut s) {
            Err(MatchingError::ShapeMismatch { what, got, .. }) => {
                assert_eq!((what, got.as_str()), ("descriptors a", "5 values"))
            }
            other => panic!("unexpected {other:?}"),
        }
    }
}
