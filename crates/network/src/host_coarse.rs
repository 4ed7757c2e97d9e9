//! The coarse descriptors on the host ([`crate::FeatureNetwork::coarse_descriptors`] without
//! a gradient, on the CPU): for each frame one product of the bias-free `[D, C]` head with
//! the channel-major `[C, h w]` features gives the channel-major descriptors, and each
//! cell's column is scaled to unit length,
//!
//! ```text
//! Y = W_c F,     y_j <- y_j / sqrt(max(|y_j|^2, 1e-12))
//! ```
//!
//! in the standard `[N, D, h, w]` layout the coarse matching reads. The tensor path permutes
//! to channels-last for the linear layer and reduces over strided channels, and its result
//! keeps the channels-last strides, so the caller's `contiguous()` copies the map once more.
//! Equal to the tensor path up to `f32` rounding.

use anchorreg_matching::sinkhorn::SinkhornScalar;
use rayon::prelude::*;

use crate::host_fine::product;

/// `[N, D, cells]` descriptors of `frames` frames of channel-major `[C, cells]` features
/// under the row-major `[D, C]` head `weight`; `None` where a slice does not fit the sizes.
pub(crate) fn coarse_descriptors(
    features: &[f32],
    weight: &[f32],
    frames: usize,
    c: usize,
    d: usize,
    cells: usize,
) -> Option<Vec<f32>> {
    if features.len() != frames * c * cells || weight.len() != d * c || cells == 0 {
        return None;
    }
    let mut out = vec![0.0f32; frames * d * cells];
    out.par_chunks_mut(d * cells)
        .zip(features.par_chunks(c * cells))
        .for_each(|(out, features)| {
            product(weight, features, d, c, cells, out);
            unit_columns(out, cells);
        });
    Some(out)
}

anchorreg_matching::simd_kernel! {
    /// Scales each column of the row-major `[rows, cells]` matrix `y` to unit length, with
    /// the tensor path's floor `1e-12` on the squared norm (generic over the precision only
    /// so that the SIMD dispatch applies; called in `f32`).
    fn unit_columns<T: SinkhornScalar>(y: &mut [T], cells: usize) -> () {
        let mut scale = vec![T::ZERO; cells];
        for row in y.chunks_exact(cells) {
            for (s, x) in scale.iter_mut().zip(row) {
                *s += *x * *x;
            }
        }
        for s in scale.iter_mut() {
            *s = T::from_f64(1.0 / s.to_f64().max(1e-12).sqrt());
        }
        for row in y.chunks_exact_mut(cells) {
            for (x, s) in row.iter_mut().zip(&scale) {
                *x = *x * *s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind, Tensor, nn};

    use crate::FeatureNetwork;
    use crate::config::{FEATURE_CHANNELS, NetworkConfig};

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn host_descriptors_equal_the_tensor_path_in_the_standard_layout() {
        let mut config = NetworkConfig::default();
        config.projection.dim = 96;
        let net = FeatureNetwork::with_seed(&config, Device::Cpu, 3).unwrap();
        for (n, h, w) in [(2, 16, 16), (1, 3, 5), (3, 7, 9)] {
            let features = Tensor::randn([n, FEATURE_CHANNELS, h, w], (Kind::Float, Device::Cpu));
            // A cell of zeros: the floor of the norm keeps it zero.
            let _ = features.get(0).narrow(1, 1, 1).narrow(2, 2, 1).fill_(0.0);
            let host = tch::no_grad(|| net.coarse_descriptors(&features).unwrap());
            assert_eq!(host.size(), vec![n, 96, h, w]);
            assert!(host.is_contiguous());
            assert!(!host.requires_grad());
            let head = net.coarse_head.as_ref().unwrap();
            let reference = tch::no_grad(|| FeatureNetwork::describe(Some(head), &features));
            let error = max_abs_diff(&host, &reference);
            assert!(error < 1e-6, "{n} x {h} x {w}: {error}");
            let zero = host.get(0).narrow(1, 1, 1).narrow(2, 2, 1);
            assert_eq!(zero.abs().max().double_value(&[]), 0.0);
        }
    }

    #[test]
    fn with_a_gradient_or_a_bias_the_tensor_path_runs() {
        let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 5).unwrap();
        let features = Tensor::randn([2, FEATURE_CHANNELS, 4, 4], (Kind::Float, Device::Cpu));
        let tracked = net.coarse_descriptors(&features).unwrap();
        assert!(tracked.requires_grad());
        let untracked = tch::no_grad(|| net.coarse_descriptors(&features).unwrap());
        assert!(max_abs_diff(&tracked.detach(), &untracked) < 1e-6);
        let vs = nn::VarStore::new(Device::Cpu);
        let biased = nn::linear(vs.root(), FEATURE_CHANNELS, 8, Default::default());
        assert!(
            tch::no_grad(|| FeatureNetwork::describe_on_host(Some(&biased), &features)).is_none()
        );
    }
}
