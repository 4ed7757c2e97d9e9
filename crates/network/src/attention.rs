//! The anchor-aware self-attention producing `Z_i` (paper, Pixel Level Matching).
//!
//! For tokens `x_p` (rows of `X`, `d` channels) with distance embeddings `r_p`,
//!
//! ```text
//! q_p = x_p W_Q + r_p W_R,   k_q = x_q W_K + r_q W_R,   v_q = x_q W_V
//! e_pq = q_p . k_q / sqrt(d),   a_pq = softmax_q(e_pq),   z_p = x_p + sum_q a_pq v_q
//! ```
//!
//! (the residual `x_p +` is a configuration switch; without distance embedding, the ablation
//! `Ours-DE`, the `r W_R` terms are omitted). Two kernels evaluate `sum_q a_pq v_q`:
//! - [`softmax_attention`]: the exact row-wise softmax, memory `O(P L)` for `P` queries
//!   and `L` keys; [`chunked_softmax_attention`] evaluates it over chunks of at most
//!   [`SOFTMAX_QUERY_CHUNK`] queries, so that the forward pass never holds more than one
//!   chunk's `chunk x L` scores besides what autograd keeps (each chunk's softmax, `P x L`
//!   in all: callers pass only the queries they read, [`FeatureNetwork::refine_at`]).
//! - [`linear_attention`]: LoFTR's linear attention, which replaces `exp(q.k / sqrt(d))` by
//!   `phi(q) . phi(k)` with `phi(x) = elu(x) + 1`, so that
//!   `z_p = phi(q_p) (sum_q phi(k_q) v_q^T) / (phi(q_p) . sum_q phi(k_q))`; memory `O(L d)`,
//!   for all pixels of a 1/2-resolution map.
//!
//! Both are equivariant to permutations of the tokens. Keys can be masked out (padding).
//!
//! [`FeatureNetwork::refine_at`]: crate::FeatureNetwork::refine_at

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::config::AttentionConfig;
use crate::tensor_util::{ensure_float, ensure_shape};
use crate::{NetworkError, Result};

/// The projections `W_Q`, `W_K`, `W_V` and (with distance embedding) `W_R`.
#[derive(Debug)]
pub struct AnchorAttention {
    pub(crate) query: nn::Linear,
    pub(crate) key: nn::Linear,
    pub(crate) value: nn::Linear,
    pub(crate) distance: Option<nn::Linear>,
    dim: i64,
    embedding_dim: i64,
    pub(crate) config: AttentionConfig,
}

fn projection(p: nn::Path, c_in: i64, c_out: i64) -> nn::Linear {
    let config = nn::LinearConfig {
        bias: false,
        ..Default::default()
    };
    nn::linear(p, c_in, c_out, config)
}

/// Builds the attention over `dim`-channel tokens on `p` (`query`, `key`, `value` and, when
/// the configuration enables the distance embedding, `distance`; all `.weight` of shape
/// `[out, in]`, no biases).
pub fn anchor_attention(p: &nn::Path, dim: i64, config: &AttentionConfig) -> AnchorAttention {
    AnchorAttention {
        query: projection(p / "query", dim, dim),
        key: projection(p / "key", dim, dim),
        value: projection(p / "value", dim, dim),
        distance: config
            .distance_embedding
            .then(|| projection(p / "distance", config.embedding_dim, dim)),
        dim,
        embedding_dim: config.embedding_dim,
        config: config.clone(),
    }
}

/// Exact attention: `softmax(q k^T / sqrt(d)) v` over `[B, L, d]` tensors, keys where
/// `key_valid [B, L]` (boolean) is false excluded. Every batch entry needs a valid key.
pub fn softmax_attention(q: &Tensor, k: &Tensor, v: &Tensor, key_valid: Option<&Tensor>) -> Tensor {
    let d = q.size()[2] as f64;
    let scores = q.matmul(&k.transpose(1, 2)) / d.sqrt();
    let scores = match key_valid {
        Some(valid) => scores.masked_fill(&valid.logical_not().unsqueeze(1), f64::NEG_INFINITY),
        None => scores,
    };
    scores.softmax(-1, Kind::Float).matmul(v)
}

/// Queries per chunk of [`chunked_softmax_attention`]: one chunk's scores take
/// `256 L` floats, 16 MiB at the `L = 16384` tokens of a 256 px input's 1/2-resolution map.
pub const SOFTMAX_QUERY_CHUNK: i64 = 256;

/// [`softmax_attention`] of `q [B, P, d]` against `k, v [B, L, d]` over chunks of at most
/// `chunk` queries, concatenated: the same values (each query's row is computed alone),
/// with at most `chunk x L` scores per batch entry alive at once in the forward pass.
/// Autograd keeps each chunk's softmax for the backward, `P x L` in all, never `L x L`
/// unless every token is a query.
pub fn chunked_softmax_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    key_valid: Option<&Tensor>,
    chunk: i64,
) -> Tensor {
    let queries = q.size()[1];
    let chunk = chunk.max(1);
    if queries <= chunk {
        return softmax_attention(q, k, v, key_valid);
    }
    let parts: Vec<Tensor> = (0..queries)
        .step_by(chunk as usize)
        .map(|start| {
            let rows = q.narrow(1, start, chunk.min(queries - start));
            softmax_attention(&rows, k, v, key_valid)
        })
        .collect();
    Tensor::cat(&parts, 1)
}

/// Linear attention (LoFTR, `phi(x) = elu(x) + 1`) over `[B, L, d]` tensors, keys where
/// `key_valid [B, L]` (boolean) is false excluded. Every batch entry needs a valid key.
pub fn linear_attention(q: &Tensor, k: &Tensor, v: &Tensor, key_valid: Option<&Tensor>) -> Tensor {
    let phi_q = q.elu() + 1.0;
    let phi_k = k.elu() + 1.0;
    let phi_k = match key_valid {
        Some(valid) => phi_k * valid.to_kind(Kind::Float).unsqueeze(-1),
        None => phi_k,
    };
    // In f32 the [d, d] sums over even 10^5 tokens stay far from overflow, so LoFTR's
    // division of the values by L (a guard for half precision) is not needed.
    let kv = phi_k.transpose(1, 2).matmul(v);
    let k_sum = phi_k.sum_dim_intlist([1].as_slice(), true, Kind::Float);
    let normaliser = phi_q.matmul(&k_sum.transpose(1, 2));
    phi_q.matmul(&kv) / normaliser.clamp_min(1e-12)
}

impl AnchorAttention {
    /// Channels of the tokens.
    pub fn dim(&self) -> i64 {
        self.dim
    }

    /// Whether the distance embedding enters the queries and keys.
    pub fn uses_distance_embedding(&self) -> bool {
        self.distance.is_some()
    }

    /// Attends over `tokens [B, L, d]` with `embedding [B, L, E]` (required exactly when the
    /// distance embedding is enabled) and optional `key_valid [B, L]` (boolean or 0/1). The
    /// kernel follows the configured mode for `L` tokens.
    pub fn forward(
        &self,
        tokens: &Tensor,
        embedding: Option<&Tensor>,
        key_valid: Option<&Tensor>,
    ) -> Result<Tensor> {
        self.forward_with_kernel(tokens, embedding, key_valid, self.softmax_for(tokens))
    }

    /// Whether the configured mode evaluates `tokens [B, L, d]` with the exact softmax.
    pub(crate) fn softmax_for(&self, tokens: &Tensor) -> bool {
        let length = tokens.size().get(1).copied().unwrap_or(0);
        self.config
            .mode
            .uses_softmax(usize::try_from(length).unwrap_or(0))
    }

    /// [`Self::forward`] with the kernel chosen by the caller: exact softmax when `softmax`,
    /// linear attention otherwise.
    pub fn forward_with_kernel(
        &self,
        tokens: &Tensor,
        embedding: Option<&Tensor>,
        key_valid: Option<&Tensor>,
        softmax: bool,
    ) -> Result<Tensor> {
        ensure_shape(tokens, "tokens", &[None, None, Some(self.dim)])?;
        ensure_float(tokens, "tokens")?;
        if let Some(r) = embedding {
            ensure_float(r, "embedding")?;
        }
        self.attend(tokens, embedding, key_valid, softmax)
    }

    /// [`Self::forward_with_kernel`] without the finiteness scans of `tokens` and
    /// `embedding` (for tensors the network computed itself from validated inputs).
    pub(crate) fn attend(
        &self,
        tokens: &Tensor,
        embedding: Option<&Tensor>,
        key_valid: Option<&Tensor>,
        softmax: bool,
    ) -> Result<Tensor> {
        ensure_shape(tokens, "tokens", &[None, None, Some(self.dim)])?;
        let size = tokens.size();
        let (b, l) = (size[0], size[1]);
        if b == 0 || l == 0 {
            return Err(NetworkError::InputShape {
                name: "tokens",
                found: size,
                expected: format!("[B >= 1, L >= 1, {}]", self.dim),
            });
        }
        let device = self.query.ws.device();
        let x = tokens.to_device(device).to_kind(Kind::Float);
        let key_valid = match key_valid {
            Some(valid) => {
                ensure_shape(valid, "key_valid", &[Some(b), Some(l)])?;
                let valid = valid.to_device(device).to_kind(Kind::Bool);
                let per_row = valid.sum_dim_intlist([1].as_slice(), false, Kind::Int64);
                let empty = per_row.eq(0).nonzero();
                if empty.size()[0] > 0 {
                    return Err(NetworkError::InputValue {
                        name: "key_valid",
                        reason: format!(
                            "batch entry {} has no valid key",
                            empty.int64_value(&[0, 0])
                        ),
                    });
                }
                Some(valid)
            }
            None => None,
        };
        let mut q = x.apply(&self.query);
        let mut k = x.apply(&self.key);
        let v = x.apply(&self.value);
        match (&self.distance, embedding) {
            (Some(w_r), Some(r)) => {
                ensure_shape(
                    r,
                    "embedding",
                    &[Some(b), Some(l), Some(self.embedding_dim)],
                )?;
                ensure_float(r, "embedding")?;
                let rw = r.to_device(device).to_kind(Kind::Float).apply(w_r);
                q += &rw;
                k += rw;
            }
            (None, None) => {}
            (Some(_), None) => {
                return Err(NetworkError::InputValue {
                    name: "embedding",
                    reason: "the distance embedding is enabled but none was given".to_string(),
                });
            }
            (None, Some(_)) => {
                return Err(NetworkError::InputValue {
                    name: "embedding",
                    reason: "given, but the distance embedding is disabled (Ours-DE)".to_string(),
                });
            }
        }
        let attended = if softmax {
            chunked_softmax_attention(&q, &k, &v, key_valid.as_ref(), SOFTMAX_QUERY_CHUNK)
        } else {
            linear_attention(&q, &k, &v, key_valid.as_ref())
        };
        Ok(if self.config.residual {
            x + attended
        } else {
            attended
        })
    }

    /// The value projection applied to `x [.., d]` (used by tests and diagnostics).
    pub fn project_values(&self, x: &Tensor) -> Tensor {
        self.value.forward(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn randn(shape: &[i64]) -> Tensor {
        Tensor::randn(shape, (Kind::Float, Device::Cpu))
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn softmax_kernel_matches_explicit_loop() {
        tch::manual_seed(3);
        let (q, k, v) = (randn(&[1, 4, 8]), randn(&[1, 4, 8]), randn(&[1, 4, 8]));
        let out = softmax_attention(&q, &k, &v, None);
        for p in 0..4 {
            let e = (k.get(0).matmul(&q.get(0).get(p)) / 8f64.sqrt()).softmax(0, Kind::Float);
            let z = e.unsqueeze(0).matmul(&v.get(0)).squeeze_dim(0);
            assert!(max_abs_diff(&z, &out.get(0).get(p)) < 1e-5);
        }
    }

    #[test]
    fn masked_keys_do_not_contribute() {
        tch::manual_seed(4);
        let (q, k, v) = (randn(&[2, 5, 8]), randn(&[2, 5, 8]), randn(&[2, 5, 8]));
        let valid =
            Tensor::from_slice(&[true, true, false, true, false, true, true, true, true, true])
                .view([2, 5]);
        for kernel in [softmax_attention, linear_attention] {
            let masked = kernel(&q, &k, &v, Some(&valid));
            // Changing the masked keys and values changes nothing.
            let noise = randn(&[2, 5, 8]) * valid.logical_not().to_kind(Kind::Float).unsqueeze(-1);
            let again = kernel(&q, &(&k + &noise), &(&v + &noise), Some(&valid));
            assert!(max_abs_diff(&masked, &again) < 1e-5);
        }
    }

    /// The dense reference, written out: `softmax(q k^T / sqrt(d))` with masked keys at
    /// `-inf`, in `f64`.
    fn dense_reference(q: &Tensor, k: &Tensor, v: &Tensor, valid: Option<&Tensor>) -> Tensor {
        let (q, k, v) = (
            q.to_kind(Kind::Double),
            k.to_kind(Kind::Double),
            v.to_kind(Kind::Double),
        );
        let d = q.size()[2] as f64;
        let mut e = q.matmul(&k.transpose(1, 2)) / d.sqrt();
        if let Some(valid) = valid {
            e = e.masked_fill(&valid.logical_not().unsqueeze(1), f64::NEG_INFINITY);
        }
        let a = (&e - e.amax([-1].as_slice(), true)).exp();
        let a = &a / a.sum_dim_intlist([-1].as_slice(), true, Kind::Double);
        a.matmul(&v)
    }

    /// Values and the gradients of `sum(out * weight)` with respect to `q`, `k`, `v`.
    fn value_and_gradients(
        kernel: impl Fn(&Tensor, &Tensor, &Tensor) -> Tensor,
        inputs: [&Tensor; 3],
        weight: &Tensor,
    ) -> (Tensor, [Tensor; 3]) {
        let leaves: Vec<Tensor> = inputs
            .iter()
            .map(|t| t.detach().copy().set_requires_grad(true))
            .collect();
        let out = kernel(&leaves[0], &leaves[1], &leaves[2]);
        (out.to_kind(Kind::Double) * weight)
            .sum(Kind::Double)
            .backward();
        let grads = [0, 1, 2].map(|i| leaves[i].grad().to_kind(Kind::Double));
        (out.detach().to_kind(Kind::Double), grads)
    }

    #[test]
    fn chunked_softmax_equals_the_dense_reference_in_values_and_gradients() {
        tch::manual_seed(11);
        // 23 queries in chunks of 5: five chunks, the last one short; 17 keys, four of
        // them masked, in two batch entries with different masks.
        let (q, k, v) = (randn(&[2, 23, 8]), randn(&[2, 17, 8]), randn(&[2, 17, 8]));
        let mut mask = vec![true; 34];
        // Keys 3, 9, 16 of entry 0 and 0, 5, 6 of entry 1 (flat index 17 + k).
        for i in [3, 9, 16, 17, 22, 23] {
            mask[i] = false;
        }
        let valid = Tensor::from_slice(&mask).view([2, 17]);
        let weight = randn(&[2, 23, 8]).to_kind(Kind::Double);
        for (chunk, valid) in [(5, Some(&valid)), (5, None), (7, Some(&valid)), (64, None)] {
            let (reference, reference_grads) = value_and_gradients(
                |q, k, v| dense_reference(q, k, v, valid),
                [&q, &k, &v],
                &weight,
            );
            let (chunked, chunked_grads) = value_and_gradients(
                |q, k, v| chunked_softmax_attention(q, k, v, valid, chunk),
                [&q, &k, &v],
                &weight,
            );
            assert!(
                max_abs_diff(&chunked, &reference) < 1e-5,
                "chunk {chunk}: values differ by {}",
                max_abs_diff(&chunked, &reference)
            );
            for (name, (a, b)) in ["q", "k", "v"]
                .iter()
                .zip(chunked_grads.iter().zip(&reference_grads))
            {
                let diff = max_abs_diff(a, b);
                assert!(diff < 1e-5, "chunk {chunk}: d/d{name} differs by {diff}");
            }
            if let Some(valid) = valid {
                // Masked keys and values receive no gradient.
                let masked = valid.logical_not().unsqueeze(-1).to_kind(Kind::Double);
                for g in &chunked_grads[1..] {
                    assert_eq!((g * &masked).abs().sum(Kind::Double).double_value(&[]), 0.0);
                }
            }
        }
    }

    #[test]
    fn every_chunk_size_gives_the_unchunked_values() {
        tch::manual_seed(12);
        let (q, k, v) = (randn(&[1, 10, 4]), randn(&[1, 6, 4]), randn(&[1, 6, 4]));
        for chunk in [1, 3, 4, 10, 11] {
            let out = chunked_softmax_attention(&q, &k, &v, None, chunk);
            assert_eq!(out.size(), vec![1, 10, 4]);
            assert!(max_abs_diff(&out, &softmax_attention(&q, &k, &v, None)) < 1e-6);
        }
    }

    #[test]
    fn linear_kernel_is_a_convex_combination_of_values() {
        tch::manual_seed(5);
        let (q, k) = (randn(&[1, 6, 4]), randn(&[1, 6, 4]));
        let v = Tensor::ones([1, 6, 4], (Kind::Float, Device::Cpu)) * 3.0;
        let out = linear_attention(&q, &k, &v, None);
        assert!(max_abs_diff(&out, &v) < 1e-5);
    }
}
