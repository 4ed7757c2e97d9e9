//! Tall-skinny dense products on row-major `n x p` blocks, parallel over row chunks
//! with rayon and sequential faer kernels inside each chunk (for these shapes this is
//! faster than one parallel GEMM, whose threads mostly wait at barriers).

use faer::{Accum, Mat, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Rows per parallel chunk.
const CHUNK: usize = 512;

/// `A^T B` for row-major `a` (`n x p`) and `b` (`n x q`): a `p x q` matrix.
pub(crate) fn gram(a: &[f64], b: &[f64], n: usize, p: usize, q: usize) -> Mat<f64> {
    let chunks = n.div_ceil(CHUNK).max(1);
    (0..chunks)
        .into_par_iter()
        .map(|c| {
            let lo = c * CHUNK;
            let hi = ((c + 1) * CHUNK).min(n);
            let mut g = Mat::<f64>::zeros(p, q);
            if hi > lo {
                let ar = MatRef::from_row_major_slice(&a[lo * p..hi * p], hi - lo, p);
                let br = MatRef::from_row_major_slice(&b[lo * q..hi * q], hi - lo, q);
                faer::linalg::matmul::matmul(
                    &mut g,
                    Accum::Replace,
                    ar.transpose(),
                    br,
                    1.0,
                    Par::Seq,
                );
            }
            g
        })
        .reduce(|| Mat::<f64>::zeros(p, q), |x, y| x + y)
}

/// `out = A M` for row-major `a` (`n x p`), `m` (`p x q`); `out` is row-major `n x q`.
pub(crate) fn mul_small(a: &[f64], n: usize, p: usize, m: MatRef<'_, f64>, out: &mut [f64]) {
    let q = m.ncols();
    out.par_chunks_mut(CHUNK * q.max(1))
        .zip(a.par_chunks(CHUNK * p.max(1)))
        .for_each(|(o, a)| {
            let rows = a.len() / p.max(1);
            faer::linalg::matmul::matmul(
                MatMut::from_row_major_slice_mut(o, rows, q),
                Accum::Replace,
                MatRef::from_row_major_slice(a, rows, p),
                m,
                1.0,
                Par::Seq,
            );
        });
    let _ = n;
}
