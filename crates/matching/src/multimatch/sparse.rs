//! Sparse storage of the pairwise matchings and of the block matrix `W`: compressed
//! sparse rows (CSR) with `u32` column indices, and the parallel sparse-times-dense
//! products the eigensolver and the factorization updates need.

use rayon::prelude::*;

use crate::MatchingError;

/// How a dense soft matching is sparsified: per row, keep the `top_k` largest entries
/// that are at least `threshold`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sparsify {
    /// Entries kept per row (at most).
    pub top_k: usize,
    /// Entries below this value are dropped.
    pub threshold: f64,
}

impl Default for Sparsify {
    /// Four entries per row, dropping those under 0.01 (a Sinkhorn plan row holds at
    /// most unit mass, so these carry nearly all of it).
    fn default() -> Self {
        Self {
            top_k: 4,
            threshold: 0.01,
        }
    }
}

/// A sparse `rows x cols` matrix in CSR form; column indices are sorted within a row.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SparseBlock {
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// `row_ptr[r]..row_ptr[r + 1]` indexes the entries of row `r` (length `rows + 1`).
    pub row_ptr: Vec<usize>,
    /// Column of each entry.
    pub col_idx: Vec<u32>,
    /// Value of each entry.
    pub values: Vec<f64>,
}

impl SparseBlock {
    /// Sparsifies a dense row-major `rows x cols` matrix (e.g. a Sinkhorn plan without
    /// its slack row and column).
    ///
    /// # Errors
    /// [`MatchingError::ShapeMismatch`] when `dense.len() != rows * cols`,
    /// [`MatchingError::NonFinite`] for NaN or infinite entries.
    pub fn from_dense(
        dense: &[f64],
        rows: usize,
        cols: usize,
        sparsify: Sparsify,
    ) -> Result<Self, MatchingError> {
        if dense.len() != rows * cols {
            return Err(MatchingError::ShapeMismatch {
                what: "dense pairwise matching",
                expected: format!("{rows} x {cols} = {}", rows * cols),
                got: format!("{}", dense.len()),
            });
        }
        if cols > u32::MAX as usize {
            return Err(MatchingError::ShapeMismatch {
                what: "dense pairwise matching columns",
                expected: format!("at most {}", u32::MAX),
                got: format!("{cols}"),
            });
        }
        if let Some(index) = dense.iter().position(|v| !v.is_finite()) {
            return Err(MatchingError::NonFinite {
                what: "dense pairwise matching",
                index,
            });
        }
        let k = sparsify.top_k.min(cols);
        let per_row: Vec<Vec<(u32, f64)>> = dense
            .par_chunks(cols.max(1))
            .take(rows)
            .map(|row| {
                // Running top-k by insertion: k is small.
                let mut best: Vec<(u32, f64)> = Vec::with_capacity(k + 1);
                for (c, &v) in row.iter().enumerate() {
                    if v < sparsify.threshold || k == 0 {
                        continue;
                    }
                    if best.len() == k && best[k - 1].1 >= v {
                        continue;
                    }
                    let pos = best.partition_point(|e| e.1 >= v);
                    best.insert(pos, (c as u32, v));
                    best.truncate(k);
                }
                best.sort_unstable_by_key(|e| e.0);
                best
            })
            .collect();
        Ok(Self::from_rows(rows, cols, per_row))
    }

    /// Builds a block from `(row, col, value)` triplets; duplicates are summed.
    ///
    /// # Errors
    /// [`MatchingError::IndexOutOfRange`] for an index past the shape,
    /// [`MatchingError::NonFinite`] for a non-finite value.
    pub fn from_triplets(
        rows: usize,
        cols: usize,
        triplets: &[(usize, usize, f64)],
    ) -> Result<Self, MatchingError> {
        let mut per_row: Vec<Vec<(u32, f64)>> = vec![Vec::new(); rows];
        for (index, &(r, c, v)) in triplets.iter().enumerate() {
            if r >= rows {
                return Err(MatchingError::IndexOutOfRange {
                    what: "sparse matching row",
                    index: r,
                    len: rows,
                });
            }
            if c >= cols || c > u32::MAX as usize {
                return Err(MatchingError::IndexOutOfRange {
                    what: "sparse matching column",
                    index: c,
                    len: cols,
                });
            }
            if !v.is_finite() {
                return Err(MatchingError::NonFinite {
                    what: "sparse matching value",
                    index,
                });
            }
            per_row[r].push((c as u32, v));
        }
        for row in &mut per_row {
            row.sort_unstable_by_key(|e| e.0);
            row.dedup_by(|b, a| {
                if a.0 == b.0 {
                    a.1 += b.1;
                    true
                } else {
                    false
                }
            });
        }
        Ok(Self::from_rows(rows, cols, per_row))
    }

    fn from_rows(rows: usize, cols: usize, per_row: Vec<Vec<(u32, f64)>>) -> Self {
        let mut row_ptr = Vec::with_capacity(rows + 1);
        row_ptr.push(0);
        let nnz: usize = per_row.iter().map(Vec::len).sum();
        let mut col_idx = Vec::with_capacity(nnz);
        let mut values = Vec::with_capacity(nnz);
        for row in per_row {
            for (c, v) in row {
                col_idx.push(c);
                values.push(v);
            }
            row_ptr.push(col_idx.len());
        }
        Self {
            rows,
            cols,
            row_ptr,
            col_idx,
            values,
        }
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.values.len()
    }

    /// The entries `(col, value)` of row `r`.
    pub fn row(&self, r: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = self.row_ptr[r]..self.row_ptr[r + 1];
        self.col_idx[range.clone()]
            .iter()
            .zip(&self.values[range])
            .map(|(&c, &v)| (c as usize, v))
    }

    /// The value at `(r, c)`, zero when not stored.
    pub fn get(&self, r: usize, c: usize) -> f64 {
        let range = self.row_ptr[r]..self.row_ptr[r + 1];
        match self.col_idx[range.clone()].binary_search(&(c as u32)) {
            Ok(k) => self.values[range.start + k],
            Err(_) => 0.0,
        }
    }

    /// The transpose, in CSR form.
    pub fn transpose(&self) -> Self {
        let mut count = vec![0usize; self.cols + 1];
        for &c in &self.col_idx {
            count[c as usize + 1] += 1;
        }
        for c in 0..self.cols {
            count[c + 1] += count[c];
        }
        let row_ptr = count.clone();
        let mut next = count;
        let mut col_idx = vec![0u32; self.nnz()];
        let mut values = vec![0.0; self.nnz()];
        for r in 0..self.rows {
            for (c, v) in self.row(r) {
                let k = next[c];
                col_idx[k] = r as u32;
                values[k] = v;
                next[c] += 1;
            }
        }
        Self {
            rows: self.cols,
            cols: self.rows,
            row_ptr,
            col_idx,
            values,
        }
    }

    /// `out = self * x` for a row-major dense `x` of `cols x p`; `out` is `rows x p`.
    ///
    /// The product gathers one row of `x` per stored entry, at random: it is bound by
    /// memory traffic, so `x` is read as an f32 copy (half the bytes) and accumulated in
    /// f64. Its relative rounding (~1e-7) is far below what the eigensolver and the
    /// factorization updates resolve.
    pub(crate) fn mul_dense(&self, x: &[f64], p: usize, out: &mut [f64]) {
        debug_assert_eq!(x.len(), self.cols * p);
        debug_assert_eq!(out.len(), self.rows * p);
        if p == 0 {
            return;
        }
        let mut x32 = vec![0.0f32; x.len()];
        x32.par_chunks_mut(4096)
            .zip(x.par_chunks(4096))
            .for_each(|(d, s)| {
                for (a, b) in d.iter_mut().zip(s) {
                    *a = *b as f32;
                }
            });
        out.par_chunks_mut(p)
            .enumerate()
            .with_min_len(64)
            .for_each(|(r, o)| {
                o.fill(0.0);
                let range = self.row_ptr[r]..self.row_ptr[r + 1];
                for (&c, &w) in self.col_idx[range.clone()].iter().zip(&self.values[range]) {
                    let c = c as usize;
                    for (oi, &xi) in o.iter_mut().zip(&x32[c * p..(c + 1) * p]) {
                        *oi += w * xi as f64;
                    }
                }
            });
    }
}
