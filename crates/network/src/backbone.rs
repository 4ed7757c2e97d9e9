//! The ResNet-18 stem of the feature extraction (paper, Feature Extraction).
//!
//! `conv1 -> bn1 -> relu` gives the fine map (64 channels, 1/2 resolution); `maxpool ->
//! layer1` gives the coarse map (64 channels, 1/4 resolution). The fine map is average-pooled
//! to the coarse resolution and concatenated in front of the coarse map along channels:
//!
//! ```text
//! F_i = [avgpool_2x2(fine_i); coarse_i]      (128 channels, 1/4 resolution)
//! ```
//!
//! Variables are named as torchvision names them (`conv1.weight`, `bn1.running_mean`,
//! `layer1.0.conv1.weight`, ...) under the path the stem is built on, so that a torchvision
//! ImageNet state dict loads with [`crate::FeatureNetwork::import_torchvision_resnet18`].
//! Random initialisation follows torchvision's: Kaiming normal (fan-out, ReLU gain) for the
//! convolutions, weight 1 and bias 0 for the batch norms.

use tch::nn;
use tch::{Kind, Tensor};

use crate::config::{BackboneConfig, COARSE_CHANNELS, FINE_CHANNELS};
use crate::{NetworkError, Result};

/// ImageNet channel means (RGB) that torchvision weights expect.
pub const IMAGENET_MEAN: [f64; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f64; 3] = [0.229, 0.224, 0.225];

/// Names (relative to the stem's path) of every tensor the stem reads from a torchvision
/// ResNet-18 state dict, in the stem's order.
pub fn torchvision_tensor_names() -> Vec<String> {
    let mut names = vec!["conv1.weight".to_string()];
    names.extend(batch_norm_names("bn1"));
    for block in 0..2 {
        for (conv, bn) in [("conv1", "bn1"), ("conv2", "bn2")] {
            names.push(format!("layer1.{block}.{conv}.weight"));
            names.extend(batch_norm_names(&format!("layer1.{block}.{bn}")));
        }
    }
    names
}

fn batch_norm_names(prefix: &str) -> [String; 4] {
    ["weight", "bias", "running_mean", "running_var"].map(|s| format!("{prefix}.{s}"))
}

/// torchvision's convolution initialisation: `kaiming_normal_(mode="fan_out", nonlinearity="relu")`.
const CONV_INIT: nn::Init = nn::Init::Kaiming {
    dist: nn::init::NormalOrUniform::Normal,
    fan: nn::init::FanInOut::FanOut,
    non_linearity: nn::init::NonLinearity::ReLU,
};

fn conv2d(p: nn::Path, c_in: i64, c_out: i64, ksize: i64, padding: i64, stride: i64) -> nn::Conv2D {
    let config = nn::ConvConfig {
        stride,
        padding,
        bias: false,
        ws_init: CONV_INIT,
        ..Default::default()
    };
    nn::conv2d(p, c_in, c_out, ksize, config)
}

fn batch_norm2d(p: nn::Path, channels: i64) -> nn::BatchNorm {
    let config = nn::BatchNormConfig {
        ws_init: nn::Init::Const(1.0),
        bs_init: nn::Init::Const(0.0),
        ..Default::default()
    };
    nn::batch_norm2d(p, channels, config)
}

/// A ResNet basic block without downsampling (all blocks of `layer1`).
#[derive(Debug)]
struct BasicBlock {
    conv1: nn::Conv2D,
    bn1: nn::BatchNorm,
    conv2: nn::Conv2D,
    bn2: nn::BatchNorm,
}

fn basic_block(p: nn::Path, channels: i64) -> BasicBlock {
    BasicBlock {
        conv1: conv2d(&p / "conv1", channels, channels, 3, 1, 1),
        bn1: batch_norm2d(&p / "bn1", channels),
        conv2: conv2d(&p / "conv2", channels, channels, 3, 1, 1),
        bn2: batch_norm2d(&p / "bn2", channels),
    }
}

impl BasicBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let ys = xs
            .apply(&self.conv1)
            .apply_t(&self.bn1, train)
            .relu()
            .apply(&self.conv2)
            .apply_t(&self.bn2, train);
        (xs + ys).relu()
    }
}

/// The three feature maps of a batch of frames. `fine` and `coarse` have channels-last
/// strides (the stem's layout; `contiguous()` gives the standard one), `features` the
/// standard layout.
#[derive(Debug)]
pub struct BackboneFeatures {
    /// `[N, 64, H/2, W/2]`: after `conv1`, `bn1`, `relu`.
    pub fine: Tensor,
    /// `[N, 64, H/4, W/4]`: after `maxpool`, `layer1`.
    pub coarse: Tensor,
    /// `F_i`, `[N, 128, H/4, W/4]`: the fine map average-pooled to 1/4, then the coarse map.
    pub features: Tensor,
}

/// The ResNet-18 stem (`conv1`, `bn1`, `layer1`).
#[derive(Debug)]
pub struct ResNetStem {
    conv1: nn::Conv2D,
    bn1: nn::BatchNorm,
    layer1: Vec<BasicBlock>,
    config: BackboneConfig,
    mean: Tensor,
    std: Tensor,
}

/// Builds the stem on `p` with torchvision's variable names below it.
pub fn resnet18_stem(p: &nn::Path, config: &BackboneConfig) -> ResNetStem {
    let device = p.device();
    ResNetStem {
        conv1: conv2d(p / "conv1", 3, FINE_CHANNELS, 7, 3, 2),
        bn1: batch_norm2d(p / "bn1", FINE_CHANNELS),
        layer1: (0..2)
            .map(|i| basic_block(p / "layer1" / i, COARSE_CHANNELS))
            .collect(),
        config: config.clone(),
        mean: Tensor::from_slice(&IMAGENET_MEAN)
            .to_kind(Kind::Float)
            .view([1, 3, 1, 1])
            .to_device(device),
        std: Tensor::from_slice(&IMAGENET_STD)
            .to_kind(Kind::Float)
            .view([1, 3, 1, 1])
            .to_device(device),
    }
}

/// Checks that `images` is `[N, 3, H, W]` with `N >= 1` and `H`, `W` positive multiples of 4.
pub fn validate_images(images: &Tensor) -> Result<()> {
    let size = images.size();
    let expected = "[N >= 1, 3, H, W] with H and W positive multiples of 4";
    let ok = size.len() == 4
        && size[0] >= 1
        && size[1] == 3
        && size[2] >= 4
        && size[3] >= 4
        && size[2] % 4 == 0
        && size[3] % 4 == 0;
    if !ok {
        return Err(NetworkError::InputShape {
            name: "images",
            found: size,
            expected: expected.to_string(),
        });
    }
    if !images.is_floating_point() {
        return Err(NetworkError::InputValue {
            name: "images",
            reason: format!("kind {:?} is not a floating-point kind", images.kind()),
        });
    }
    crate::tensor_util::ensure_finite(images, "images")
}

impl ResNetStem {
    /// Extracts the fine, coarse and concatenated maps of `images` (`[N, 3, H, W]`, RGB in
    /// `[0, 1]`, `H` and `W` multiples of 4). `train` selects batch statistics in the batch
    /// norms (unless the configuration freezes them).
    pub fn forward_t(&self, images: &Tensor, train: bool) -> Result<BackboneFeatures> {
        validate_images(images)?;
        let device = self.mean.device();
        let xs = images.to_device(device).to_kind(Kind::Float);
        let xs = if self.config.imagenet_normalization {
            (xs - &self.mean) / &self.std
        } else {
            xs
        };
        let bn_train = train && !self.config.freeze_batch_norm;
        // The stem runs channels-last (NHWC strides under the NCHW shape, which every op
        // here keeps): libtorch's max-pool is vectorized only in that layout (an NCHW
        // max-pool of two 256 x 256 frames took 8.9 ms, channels-last 0.5), and oneDNN's
        // convolutions prefer it. `features` is returned in the standard layout.
        let xs = xs.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2]);
        let fine = xs.apply(&self.conv1).apply_t(&self.bn1, bn_train).relu();
        let mut coarse = fine.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        for block in &self.layer1 {
            coarse = block.forward_t(&coarse, bn_train);
        }
        let pooled = fine.avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None::<i64>);
        let features = Tensor::cat(&[&pooled, &coarse], 1).contiguous();
        Ok(BackboneFeatures {
            fine,
            coarse,
            features,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn torchvision_names_cover_every_stem_variable() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _stem = resnet18_stem(&vs.root(), &BackboneConfig::default());
        let mut stored: Vec<String> = vs.variables().into_keys().collect();
        stored.sort();
        let mut names = torchvision_tensor_names();
        names.sort();
        assert_eq!(stored, names);
        assert_eq!(names.len(), 1 + 4 + 2 * 2 * (1 + 4));
    }

    #[test]
    fn image_shape_must_be_a_multiple_of_four() {
        let images = Tensor::zeros([1, 3, 30, 32], (Kind::Float, Device::Cpu));
        assert!(matches!(
            validate_images(&images),
            Err(NetworkError::InputShape { name: "images", .. })
        ));
        let gray = Tensor::zeros([1, 1, 32, 32], (Kind::Float, Device::Cpu));
        assert!(validate_images(&gray).is_err());
    }

    #[test]
    fn nan_image_is_rejected() {
        let images = Tensor::zeros([1, 3, 8, 8], (Kind::Float, Device::Cpu));
        let _ = images.get(0).get(0).get(0).get(0).fill_(f64::NAN);
        assert!(matches!(
            validate_images(&images),
            Err(NetworkError::InputValue { name: "images", .. })
        ));
    }

    #[test]
    fn shapes_at_one_half_and_one_quarter() {
        tch::manual_seed(1);
        let vs = nn::VarStore::new(Device::Cpu);
        let stem = resnet18_stem(&vs.root(), &BackboneConfig::default());
        let images = Tensor::rand([2, 3, 32, 48], (Kind::Float, Device::Cpu));
        let out = tch::no_grad(|| stem.forward_t(&images, false)).unwrap();
        assert_eq!(out.fine.size(), vec![2, 64, 16, 24]);
        assert_eq!(out.coarse.size(), vec![2, 64, 8, 12]);
        assert_eq!(out.features.size(), vec![2, 128, 8, 12]);
        // The first 64 channels are the pooled fine map.
        let pooled = out
            .fine
            .avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None::<i64>);
        let diff = (out.features.narrow(1, 0, 64) - pooled)
            .abs()
            .max()
            .double_value(&[]);
        assert!(diff < 1e-6, "{diff}");
    }
}
