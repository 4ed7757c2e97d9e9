//! Candidate pairs of a coarse matching that does not score every pair of cells: block
//! means first, then the cells of the best blocks.
//!
//! Both descriptor grids are cut into `block x block` blocks of cells. The score of two
//! blocks is the scaled inner product of their mean descriptors, which is the mean of the
//! `block^4` cell scores between them:
//!
//! ```text
//! B_IJ = scale * <mean_{i in I} a_i, mean_{j in J} b_j> = mean_{i in I, j in J} S_ij.
//! ```
//!
//! Block `J` is a candidate of block `I` when it is among the `per_block` best blocks of
//! `I`'s row of `B`, or `I` is among the `per_block` best of `J`'s column (so that both
//! frames propose). A cell `i` is then scored exactly, `S_ij = scale * <a_i, b_j>`, against
//! every cell `j` of its block's candidates, which gives the pattern of a sparse Sinkhorn
//! ([`crate::sinkhorn::sparse`]). With 2 x 2 blocks and 16 per block, a 64 x 64 grid
//! stores 2-4 % of the 4096^2 pairs.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::MatchingError;
use crate::similarity::transposed;
use crate::sinkhorn::SinkhornScalar;
use crate::sinkhorn::scalar::{dot, simd_kernel};
use crate::sinkhorn::sparse::SparseScores;

/// How candidate pairs are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockCandidates {
    /// Side of a block, in cells.
    pub block: usize,
    /// Best blocks kept per block row and per block column of `B`.
    pub per_block: usize,
}

/// A descriptor grid: row-major `(h * w) x d` values, the descriptor of cell `y * w + x`
/// in row `y * w + x` (the layout of a `[h, w, D]` feature map).
#[derive(Debug, Clone, Copy)]
pub struct DescriptorGrid<'a> {
    /// The values.
    pub values: &'a [f32],
    /// Grid height in cells.
    pub height: usize,
    /// Grid width in cells.
    pub width: usize,
}

impl DescriptorGrid<'_> {
    fn cells(&self) -> usize {
        self.height * self.width
    }

    /// Block of each cell, and the cells of each block (in increasing order).
    fn blocks(&self, side: usize) -> (Vec<u32>, Vec<Vec<u32>>) {
        let bw = self.width.div_ceil(side);
        let bh = self.height.div_ceil(side);
        let mut of_cell = vec![0u32; self.cells()];
        let mut cells = vec![Vec::with_capacity(side * side); bw * bh];
        for y in 0..self.height {
            for x in 0..self.width {
                let b = (y / side) * bw + x / side;
                of_cell[y * self.width + x] = b as u32;
                cells[b].push((y * self.width + x) as u32);
            }
        }
        (of_cell, cells)
    }
}

/// Mean descriptor of each block, row-major `blocks x d`.
fn block_means(grid: &DescriptorGrid<'_>, d: usize, cells_of: &[Vec<u32>]) -> Vec<f32> {
    let mut means = vec![0.0f32; d * cells_of.len()];
    for (mean, cells) in means.chunks_mut(d).zip(cells_of) {
        for &i in cells {
            let row = &grid.values[i as usize * d..(i as usize + 1) * d];
            for (m, x) in mean.iter_mut().zip(row) {
                *m += *x;
            }
        }
        let inv = 1.0 / cells.len() as f32;
        for m in mean.iter_mut() {
            *m *= inv;
        }
    }
    means
}

/// `out = scale * A B^T` for row-major `A` (`m x d`) and `B` (`n x d`), row blocks of the
/// product in parallel.
fn scores_of_rows(a: &[f32], b: &[f32], d: usize, scale: f32) -> Vec<f32> {
    const ROWS_PER_JOB: usize = 64;
    let (m, n) = (a.len() / d, b.len() / d);
    let mut out = vec![0.0f32; m * n];
    let b = MatRef::from_row_major_slice(b, n, d);
    out.par_chunks_mut(ROWS_PER_JOB * n)
        .zip(a.par_chunks(ROWS_PER_JOB * d))
        .for_each(|(rows, a_rows)| {
            let count = a_rows.len() / d;
            faer::linalg::matmul::matmul(
                MatMut::from_row_major_slice_mut(rows, count, n),
                Accum::Replace,
                MatRef::from_row_major_slice(a_rows, count, d),
                b.transpose(),
                scale,
                Par::Seq,
            );
        });
    out
}

/// Indices of the `k` largest entries of `row` (all of them if `k >= row.len()`), ties to
/// the smaller index, in no particular order.
///
/// The `k` largest maxima of the row's lane blocks are `k` distinct entries, so the `k`-th
/// largest entry is at least the `k`-th largest block maximum `t`: only the entries `>= t`
/// of the blocks reaching `t` are collected, and the exact selection runs on those few.
fn top_k(row: &[f32], k: usize, scratch: &mut TopKScratch) -> Vec<u32> {
    const LANES: usize = 16;
    if k >= row.len() {
        return (0..row.len() as u32).collect();
    }
    let (blocks, rest) = row.as_chunks::<LANES>();
    let largest = |xs: &[f32]| {
        xs.iter()
            .fold(f32::NEG_INFINITY, |m, &x| if x > m { x } else { m })
    };
    let maxima = &mut scratch.maxima;
    maxima.clear();
    maxima.extend(blocks.iter().map(|b| largest(b)));
    if !rest.is_empty() {
        maxima.push(largest(rest));
    }
    let order = &mut scratch.order;
    order.clear();
    order.extend_from_slice(maxima);
    let threshold = if order.len() > k {
        *order.select_nth_unstable_by(k - 1, |x, y| y.total_cmp(x)).1
    } else {
        f32::NEG_INFINITY
    };
    let kept = &mut scratch.kept;
    kept.clear();
    for (c, &mx) in maxima.iter().enumerate() {
        if mx < threshold {
            continue;
        }
        let first = c * LANES;
        let block = &row[first..(first + LANES).min(row.len())];
        for (o, &x) in block.iter().enumerate() {
            if x >= threshold {
                kept.push((x, (first + o) as u32));
            }
        }
    }
    let better = |x: &(f32, u32), y: &(f32, u32)| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1));
    if kept.len() > k {
        kept.select_nth_unstable_by(k - 1, better);
        kept.truncate(k);
    }
    kept.iter().map(|&(_, j)| j).collect()
}

/// Buffers of [`top_k`], kept between rows.
#[derive(Default)]
struct TopKScratch {
    maxima: Vec<f32>,
    order: Vec<f32>,
    kept: Vec<(f32, u32)>,
}

/// The cells of `blocks` (sorted block indices of `grid`'s `side x side` blocks), in
/// increasing order: a block row at a time, each cell row across its blocks.
fn cells_of_blocks(blocks: &[u32], grid: &DescriptorGrid<'_>, side: usize) -> Vec<u32> {
    let bw = grid.width.div_ceil(side);
    let mut cells = Vec::with_capacity(blocks.len() * side * side);
    let mut start = 0;
    while start < blocks.len() {
        let by = blocks[start] as usize / bw;
        let end = start + blocks[start..].partition_point(|&b| b as usize / bw == by);
        for y in by * side..((by + 1) * side).min(grid.height) {
            for &b in &blocks[start..end] {
                let bx = b as usize % bw;
                let row = y * grid.width;
                let x_end = ((bx + 1) * side).min(grid.width);
                cells.extend((row + bx * side..row + x_end).map(|c| c as u32));
            }
        }
        start = end;
    }
    cells
}

simd_kernel! {
    /// `out[r][k] = scale * <rows[r], b_rows[cols[k]]>` for the descriptor rows of one
    /// block's cells (length `d` each, `rows.len() / d` of them) against its candidate
    /// columns: each column's row is read once for all the block's cells, and four rows
    /// at a time keep four independent accumulations in flight.
    fn block_dots<T: SinkhornScalar>(
        rows: &[T],
        b_rows: &[T],
        cols: &[u32],
        d: usize,
        scale: T,
        out: &mut [T],
    ) -> () {
        let n = cols.len();
        let count = rows.len() / d;
        for (k, &j) in cols.iter().enumerate() {
            let j = j as usize;
            let b = &b_rows[j * d..(j + 1) * d];
            let mut r = 0;
            while r + 4 <= count {
                let group = &rows[r * d..(r + 4) * d];
                let sums = dot4(group, b, d);
                for (q, s) in sums.iter().enumerate() {
                    out[(r + q) * n + k] = scale * *s;
                }
                r += 4;
            }
            while r < count {
                out[r * n + k] = scale * dot(&rows[r * d..(r + 1) * d], b);
                r += 1;
            }
        }
    }
}

/// The dot products of four consecutive rows of length `d` in `group` with `b`.
#[inline(always)]
fn dot4<T: SinkhornScalar>(group: &[T], b: &[T], d: usize) -> [T; 4] {
    const LANES: usize = 8;
    let rows: [&[T]; 4] = core::array::from_fn(|q| &group[q * d..(q + 1) * d]);
    let mut acc = [[T::ZERO; LANES]; 4];
    let full = d / LANES * LANES;
    for base in (0..full).step_by(LANES) {
        let y = &b[base..base + LANES];
        for (a, row) in acc.iter_mut().zip(&rows) {
            let x = &row[base..base + LANES];
            for l in 0..LANES {
                a[l] += x[l] * y[l];
            }
        }
    }
    core::array::from_fn(|q| {
        let tail = rows[q][full..]
            .iter()
            .zip(&b[full..])
            .fold(T::ZERO, |s, (x, y)| s + *x * *y);
        acc[q].iter().fold(tail, |s, x| s + *x)
    })
}

/// The candidate pattern of two descriptor grids (see the [module docs](self)) with the
/// exact scores `scale * <a_i, b_j>` of its pairs.
///
/// ```
/// use anchorreg_matching::candidates::{BlockCandidates, DescriptorGrid, candidate_scores};
/// // 1-channel descriptors on 2 x 4 grids; each cell scores every cell of the best block.
/// let a = [1.0_f32, 1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0];
/// let b = [-1.0_f32, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0];
/// let grid = |values| DescriptorGrid { values, height: 2, width: 4 };
/// let options = BlockCandidates { block: 2, per_block: 1 };
/// let s = candidate_scores(grid(&a), grid(&b), 1, 2.0, options)?;
/// // Cell 0 (block 0, mean +1) and block 1 of b (cells 2, 3, 6, 7, mean +1).
/// assert_eq!(s.row(0), (&[2, 3, 6, 7][..], &[2.0, 2.0, 2.0, 2.0][..]));
/// # Ok::<(), anchorreg_matching::MatchingError>(())
/// ```
///
/// # Errors
/// [`MatchingError::ShapeMismatch`] for descriptor lengths that are not `d x h x w`,
/// [`MatchingError::Empty`] for an empty grid or `d = 0`,
/// [`MatchingError::InvalidParameter`] for a zero block side or count,
/// [`MatchingError::NonFinite`] for a NaN or infinite descriptor value.
pub fn candidate_scores(
    a: DescriptorGrid<'_>,
    b: DescriptorGrid<'_>,
    d: usize,
    scale: f32,
    options: BlockCandidates,
) -> Result<SparseScores<f32>, MatchingError> {
    for (what, grid) in [
        ("candidate descriptors a", &a),
        ("candidate descriptors b", &b),
    ] {
        if grid.cells() == 0 || d == 0 {
            return Err(MatchingError::Empty { what });
        }
        if grid.values.len() != d * grid.cells() {
            return Err(MatchingError::ShapeMismatch {
                what,
                expected: format!("{d} x {} x {}", grid.height, grid.width),
                got: format!("{} values", grid.values.len()),
            });
        }
        if let Some(index) = grid.values.iter().position(|v| !v.is_finite()) {
            return Err(MatchingError::NonFinite { what, index });
        }
    }
    for (what, value) in [
        ("candidate block side", options.block),
        ("candidate blocks per block", options.per_block),
    ] {
        if value == 0 {
            return Err(MatchingError::InvalidParameter { what, value: 0.0 });
        }
    }
    let (block_of_a, cells_of_a) = a.blocks(options.block);
    let (_, cells_of_b) = b.blocks(options.block);
    let (na, nb) = (cells_of_a.len(), cells_of_b.len());
    let block_scores = scores_of_rows(
        &block_means(&a, d, &cells_of_a),
        &block_means(&b, d, &cells_of_b),
        d,
        1.0,
    );
    // Both frames propose: each block row's best columns, each block column's best rows.
    let mut proposed: Vec<Vec<u32>> = block_scores
        .par_chunks(nb)
        .map_init(TopKScratch::default, |scratch, row| {
            top_k(row, options.per_block, scratch)
        })
        .collect();
    let columns = transposed(&block_scores, na, nb);
    let by_column: Vec<Vec<u32>> = columns
        .par_chunks(na)
        .map_init(TopKScratch::default, |scratch, col| {
            top_k(col, options.per_block, scratch)
        })
        .collect();
    for (j, rows) in by_column.iter().enumerate() {
        for &i in rows {
            proposed[i as usize].push(j as u32);
        }
    }
    // Per block of `a`: the cells of its candidate blocks, in increasing order.
    let candidate_cells: Vec<Vec<u32>> = proposed
        .into_par_iter()
        .map(|mut blocks| {
            blocks.sort_unstable();
            blocks.dedup();
            cells_of_blocks(&blocks, &b, options.block)
        })
        .collect();
    let mut row_offsets = Vec::with_capacity(a.cells() + 1);
    row_offsets.push(0);
    let mut col_indices = Vec::new();
    for &block in &block_of_a {
        col_indices.extend_from_slice(&candidate_cells[block as usize]);
        row_offsets.push(col_indices.len());
    }
    let (a_rows, b_rows) = (a.values, b.values);
    // Per block of `a`: its cells' rows gathered, then their scores against the shared
    // candidate columns; then each cell's scores to its place in the rows.
    let per_block: Vec<Vec<f32>> = cells_of_a
        .par_iter()
        .zip(&candidate_cells)
        .map(|(cells, cols)| {
            let rows: Vec<f32> = cells
                .iter()
                .flat_map(|&i| a_rows[i as usize * d..(i as usize + 1) * d].iter().copied())
                .collect();
            let mut out = vec![0.0f32; cells.len() * cols.len()];
            block_dots(&rows, b_rows, cols, d, scale, &mut out);
            out
        })
        .collect();
    let mut values = vec![0.0f32; col_indices.len()];
    for ((cells, cols), scores) in cells_of_a.iter().zip(&candidate_cells).zip(&per_block) {
        for (&i, row) in cells.iter().zip(scores.chunks(cols.len().max(1))) {
            let at = row_offsets[i as usize];
            values[at..at + cols.len()].copy_from_slice(&row[..cols.len()]);
        }
    }
    Ok(SparseScores {
        rows: a.cells(),
        cols: b.cells(),
        row_offsets,
        col_indices,
        values,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_grid(rng: &mut ChaCha8Rng, d: usize, h: usize, w: usize) -> Vec<f32> {
        (0..d * h * w)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect()
    }

    /// `<a_i, b_j>` of row-major descriptors, term by term.
    fn exact(a: &[f32], b: &[f32], d: usize, i: usize, j: usize) -> f32 {
        (0..d).map(|c| a[i * d + c] * b[j * d + c]).sum()
    }

    /// The block scores by definition: the mean of the cell scores between two blocks.
    fn block_score(
        a: &DescriptorGrid,
        b: &DescriptorGrid,
        d: usize,
        ci: &[u32],
        cj: &[u32],
    ) -> f32 {
        let mut sum = 0.0;
        for &i in ci {
            for &j in cj {
                sum += exact(a.values, b.values, d, i as usize, j as usize);
            }
        }
        sum / (ci.len() * cj.len()) as f32
    }

    #[test]
    fn pattern_is_the_union_of_both_frames_best_blocks_with_exact_scores() {
        let mut rng = ChaCha8Rng::seed_from_u64(51);
        // Odd sides: the last block row and column are partial; 13 channels run the
        // lane loop and its tail.
        let (d, ha, wa, hb, wb) = (13, 7, 6, 5, 9);
        let (va, vb) = (
            random_grid(&mut rng, d, ha, wa),
            random_grid(&mut rng, d, hb, wb),
        );
        let a = DescriptorGrid {
            values: &va,
            height: ha,
            width: wa,
        };
        let b = DescriptorGrid {
            values: &vb,
            height: hb,
            width: wb,
        };
        let options = BlockCandidates {
            block: 2,
            per_block: 3,
        };
        let got = candidate_scores(a, b, d, 1.5, options).unwrap();
        got.check().unwrap();
        let (block_of_a, cells_a) = a.blocks(2);
        let (block_of_b, cells_b) = b.blocks(2);
        let scores: Vec<Vec<f32>> = cells_a
            .iter()
            .map(|ci| {
                cells_b
                    .iter()
                    .map(|cj| block_score(&a, &b, d, ci, cj))
                    .collect()
            })
            .collect();
        let rank_in = |xs: &[f32], k: usize| {
            // Blocks strictly better than k, ties to the smaller index.
            xs.iter()
                .enumerate()
                .filter(|&(j, x)| *x > xs[k] || (*x == xs[k] && j < k))
                .count()
        };
        for i in 0..a.cells() {
            let (cols, vals) = got.row(i);
            let bi = block_of_a[i] as usize;
            for j in 0..b.cells() {
                let bj = block_of_b[j] as usize;
                let column: Vec<f32> = scores.iter().map(|r| r[bj]).collect();
                let expected = rank_in(&scores[bi], bj) < 3 || rank_in(&column, bi) < 3;
                let at = cols.iter().position(|&c| c as usize == j);
                assert_eq!(at.is_some(), expected, "cell {i} vs {j}");
                if let Some(k) = at {
                    let want = 1.5 * exact(&va, &vb, d, i, j);
                    approx::assert_relative_eq!(vals[k], want, epsilon = 1e-5, max_relative = 1e-5);
                }
            }
        }
    }

    #[test]
    fn top_k_equals_a_full_sort_ties_included() {
        let mut rng = ChaCha8Rng::seed_from_u64(53);
        let mut scratch = TopKScratch::default();
        for (len, levels, k) in [
            (1000, 0, 16),
            (1000, 5, 16),
            (37, 3, 4),
            (40, 0, 40),
            (5, 2, 9),
            (17, 0, 1),
        ] {
            let row: Vec<f32> = (0..len)
                .map(|_| match levels {
                    0 => rng.random_range(-1.0..1.0),
                    l => rng.random_range(0..l) as f32,
                })
                .collect();
            let mut want: Vec<u32> = (0..len as u32).collect();
            want.sort_by(|&x, &y| row[y as usize].total_cmp(&row[x as usize]).then(x.cmp(&y)));
            want.truncate(k);
            want.sort_unstable();
            let mut got = top_k(&row, k, &mut scratch);
            got.sort_unstable();
            assert_eq!(got, want, "len {len}, levels {levels}, k {k}");
        }
    }

    #[test]
    fn enough_blocks_store_every_pair() {
        let mut rng = ChaCha8Rng::seed_from_u64(52);
        let va = random_grid(&mut rng, 3, 4, 4);
        let vb = random_grid(&mut rng, 3, 4, 6);
        let a = DescriptorGrid {
            values: &va,
            height: 4,
            width: 4,
        };
        let b = DescriptorGrid {
            values: &vb,
            height: 4,
            width: 6,
        };
        let got = candidate_scores(
            a,
            b,
            3,
            1.0,
            BlockCandidates {
                block: 2,
                per_block: 6,
            },
        )
        .unwrap();
        assert_eq!(got.values.len(), 16 * 24);
        for (k, x) in got.values.iter().enumerate() {
            let (i, j) = (k / 24, k % 24);
            approx::assert_relative_eq!(*x, exact(&va, &vb, 3, i, j), max_relative = 1e-5);
        }
    }

    #[test]
    fn bad_grids_and_options_are_typed_errors() {
        let v = vec![0.5f32; 2 * 3 * 3];
        let grid = DescriptorGrid {
            values: &v,
            height: 3,
            width: 3,
        };
        let ok = BlockCandidates {
            block: 2,
            per_block: 2,
        };
        assert!(candidate_scores(grid, grid, 2, 1.0, ok).is_ok());
        let short = DescriptorGrid {
            values: &v[1..],
            ..grid
        };
        assert!(matches!(
            candidate_scores(short, grid, 2, 1.0, ok),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        let mut nan = v.clone();
        nan[4] = f32::NAN;
        let bad = DescriptorGrid {
            values: &nan,
            ..grid
        };
        assert_eq!(
            candidate_scores(grid, bad, 2, 1.0, ok).unwrap_err(),
            MatchingError::NonFinite {
                what: "candidate descriptors b",
                index: 4
            }
        );
        let zero = BlockCandidates {
            block: 0,
            per_block: 2,
        };
        assert!(matches!(
            candidate_scores(grid, grid, 2, 1.0, zero),
            Err(MatchingError::InvalidParameter { .. })
        ));
        let empty = DescriptorGrid {
            values: &[],
            height: 0,
            width: 3,
        };
        assert!(matches!(
            candidate_scores(empty, grid, 2, 1.0, ok),
            Err(MatchingError::Empty { .. })
        ));
    }
}
