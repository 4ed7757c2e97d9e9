//! [`FeatureNetwork`]: every learned part of the method in one `VarStore`, with the forward
//! passes the trainer calls.
//!
//! Variable layout (names as stored in checkpoints):
//! - `backbone.*`: the ResNet-18 stem with torchvision's names (`backbone.conv1.weight`, ...).
//! - `attention.{query,key,value,distance}.weight`: `W_Q`, `W_K`, `W_V`, `W_R`.
//! - `coarse_head.weight`, `fine_head.weight`: the 1x1 descriptor projections (when enabled).
//! - `pose_gru.*`: the GRU pose block.
//! - `scalars.*`: the learned scalars.

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::attention::{AnchorAttention, anchor_attention};
use crate::backbone::{BackboneFeatures, ResNetStem, resnet18_stem, validate_images};
use crate::checkpoint::Initialization;
use crate::config::{FEATURE_CHANNELS, NetworkConfig};
use crate::embedding::{AnchorGeometry, FlatGeometry, distance_embedding};
use crate::gru::{PoseGru, pose_gru};
use crate::scalars::{LearnedScalars, learned_scalars};
use crate::tensor_util::{ensure_float, ensure_shape, tracks_gradient};
use crate::{NetworkError, Result};

/// The outputs of [`FeatureNetwork::forward_t`].
#[derive(Debug)]
pub struct NetworkOutput {
    /// The backbone maps, `F_i` among them (`features`, `[N, 128, H/4, W/4]`).
    pub backbone: BackboneFeatures,
    /// `Z_i`, `[N, 128, H/2, W/2]`: the attention output on the upsampled `F_i`.
    pub fine: Tensor,
    /// `[N, D, H/4, W/4]`: unit-norm descriptors of `F_i` for the anchor matching.
    pub coarse_descriptors: Tensor,
    /// `[N, D, H/2, W/2]`: unit-norm descriptors of `Z_i` for the pixel-level matching.
    pub fine_descriptors: Tensor,
}

/// `Z_i` restricted to `w x w` windows around anchor pixels.
#[derive(Debug)]
pub struct WindowFeatures {
    /// `[N, K, 128, w, w]`: the attention output at every window pixel.
    pub features: Tensor,
    /// `[N, K, w, w]`, boolean: which window pixels lie inside the map (outside ones are
    /// clamped copies of the border and were masked out as keys).
    pub valid: Tensor,
    /// `[N, K, w, w, 2]`, int64: the `(x, y)` pixel of every window entry (clamped).
    pub pixels: Tensor,
}

/// The feature network: backbone, anchor-aware attention, descriptor heads, GRU pose block
/// and learned scalars.
#[derive(Debug)]
pub struct FeatureNetwork {
    pub(crate) vs: nn::VarStore,
    pub(crate) config: NetworkConfig,
    pub(crate) initialization: Initialization,
    backbone: ResNetStem,
    pub(crate) attention: AnchorAttention,
    pub(crate) coarse_head: Option<nn::Linear>,
    pub(crate) fine_head: Option<nn::Linear>,
    pose_gru: PoseGru,
    scalars: LearnedScalars,
}

impl FeatureNetwork {
    /// Builds a randomly initialised network (Kaiming, from libtorch's current random state)
    /// on `device`.
    pub fn new(config: &NetworkConfig, device: Device) -> Result<Self> {
        Self::build(config, device, Initialization::kaiming(None))
    }

    /// Builds a randomly initialised network after seeding libtorch with `seed`
    /// (`tch::manual_seed`): the same seed gives bit-identical parameters.
    pub fn with_seed(config: &NetworkConfig, device: Device, seed: u64) -> Result<Self> {
        tch::manual_seed(seed as i64);
        if device.is_cuda() {
            tch::Cuda::manual_seed_all(seed);
        }
        Self::build(config, device, Initialization::kaiming(Some(seed)))
    }

    pub(crate) fn build(
        config: &NetworkConfig,
        device: Device,
        initialization: Initialization,
    ) -> Result<Self> {
        config.validate()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let backbone = resnet18_stem(&(&root / "backbone"), &config.backbone);
        let attention =
            anchor_attention(&(&root / "attention"), FEATURE_CHANNELS, &config.attention);
        let head = |name: &str| {
            config.projection.enabled.then(|| {
                nn::linear(
                    &root / name,
                    FEATURE_CHANNELS,
                    config.projection.dim,
                    nn::LinearConfig {
                        bias: false,
                        ..Default::default()
                    },
                )
            })
        };
        let coarse_head = head("coarse_head");
        let fine_head = head("fine_head");
        let pose_gru = pose_gru(&(&root / "pose_gru"), &config.pose_gru);
        let scalars = learned_scalars(&(&root / "scalars"), &config.scalars, &config.attention);
        Ok(Self {
            vs,
            config: config.clone(),
            initialization,
            backbone,
            attention,
            coarse_head,
            fine_head,
            pose_gru,
            scalars,
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }

    /// How the parameters were initialised (recorded in every checkpoint).
    pub fn initialization(&self) -> &Initialization {
        &self.initialization
    }

    /// The device holding the parameters.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The variable store (for optimisers: `nn::Adam::default().build(net.var_store(), lr)`).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// Every trainable parameter (batch-norm running statistics excluded).
    pub fn trainable_variables(&self) -> Vec<Tensor> {
        self.vs.trainable_variables()
    }

    /// Every variable by name, sorted, with its shape.
    pub fn variable_shapes(&self) -> Vec<(String, Vec<i64>)> {
        let mut shapes: Vec<(String, Vec<i64>)> = self
            .vs
            .variables()
            .into_iter()
            .map(|(name, t)| (name, t.size()))
            .collect();
        shapes.sort();
        shapes
    }

    /// The anchor-aware attention.
    pub fn attention(&self) -> &AnchorAttention {
        &self.attention
    }

    /// The GRU pose block.
    pub fn pose_gru(&self) -> &PoseGru {
        &self.pose_gru
    }

    /// The learned scalars.
    pub fn scalars(&self) -> &LearnedScalars {
        &self.scalars
    }

    /// Backbone features of `images` (`[N, 3, H, W]`, RGB in `[0, 1]`, `H` and `W` multiples
    /// of 4). `train` selects batch statistics in the batch norms.
    pub fn extract(&self, images: &Tensor, train: bool) -> Result<BackboneFeatures> {
        self.backbone.forward_t(images, train)
    }

    /// Checks `F_i` (`[N >= 1, 128, h >= 1, w >= 1]`, finite floats) and returns its shape.
    pub(crate) fn feature_shape(features: &Tensor) -> Result<Vec<i64>> {
        ensure_shape(
            features,
            "features",
            &[None, Some(FEATURE_CHANNELS), None, None],
        )?;
        ensure_float(features, "features")?;
        let size = features.size();
        if size[0] < 1 || size[2] < 1 || size[3] < 1 {
            return Err(NetworkError::InputShape {
                name: "features",
                found: size,
                expected: "[N >= 1, 128, h >= 1, w >= 1]".to_string(),
            });
        }
        Ok(size)
    }

    /// `F_i [N, 128, h, w]` upsampled bilinearly to `[N, 128, 2h, 2w]`.
    pub fn upsample_features(&self, features: &Tensor) -> Result<Tensor> {
        let size = Self::feature_shape(features)?;
        Ok(features
            .to_device(self.device())
            .to_kind(Kind::Float)
            .upsample_bilinear2d([size[2] * 2, size[3] * 2], false, None, None))
    }

    pub(crate) fn embedding_for(&self, geometry: Option<&FlatGeometry>) -> Result<Option<Tensor>> {
        match (self.attention.uses_distance_embedding(), geometry) {
            (true, Some(g)) => Ok(Some(distance_embedding(
                g,
                &self.scalars.sigma_d(),
                self.config.attention.embedding_dim,
            )?)),
            (true, None) => Err(NetworkError::InputValue {
                name: "geometry",
                reason: "the distance embedding is enabled; points and anchors are required"
                    .to_string(),
            }),
            (false, _) => Ok(None),
        }
    }

    /// `Z_i` over the full 1/2-resolution map: `F_i` (`[N, 128, h, w]`) is upsampled to
    /// `2h x 2w` and every pixel attends to every pixel of its frame (kernel per the
    /// configured mode). `geometry` (points on the `2h x 2w` grid, anchors) is required when
    /// the distance embedding is enabled and ignored otherwise.
    pub fn refine(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
    ) -> Result<Tensor> {
        let up = self.upsample_features(features)?;
        let size = up.size();
        let (n, c, h, w) = (size[0], size[1], size[2], size[3]);
        let flat = match geometry.filter(|_| self.attention.uses_distance_embedding()) {
            Some(g) => Some(g.flatten(n, h, w, self.device())?),
            None => None,
        };
        let embedding = self.embedding_for(flat.as_ref())?;
        let tokens = up.view([n, c, h * w]).permute([0, 2, 1]);
        let softmax = self.attention.softmax_for(&tokens);
        let z = self
            .attention
            .attend(&tokens, embedding.as_ref(), None, softmax)?;
        Ok(z.permute([0, 2, 1]).contiguous().view([n, c, h, w]))
    }

    /// `Z_i` restricted to `window x window` windows around anchor pixels: `F_i` is upsampled
    /// to 1/2 resolution, the pixels of all windows of a frame are gathered into one token set
    /// (`K * window^2` tokens) and attend to each other (kernel per the configured mode;
    /// out-of-map window pixels are masked out as keys).
    ///
    /// `centers [N, K, 2]`: `(x, y)` anchor pixels on the 1/2-resolution grid (rounded to the
    /// nearest pixel; must lie inside the map). `window` must be odd.
    pub fn refine_windows(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
        centers: &Tensor,
        window: i64,
    ) -> Result<WindowFeatures> {
        if window < 1 || window % 2 == 0 {
            return Err(NetworkError::InputValue {
                name: "window",
                reason: format!("{window} is not a positive odd size"),
            });
        }
        let up = self.upsample_features(features)?;
        let size = up.size();
        let (n, c, h, w) = (size[0], size[1], size[2], size[3]);
        ensure_shape(centers, "centers", &[Some(n), None, Some(2)])?;
        let k = centers.size()[1];
        if k < 1 {
            return Err(NetworkError::InputShape {
                name: "centers",
                found: centers.size(),
                expected: format!("[{n}, K >= 1, 2]"),
            });
        }
        let device = self.device();
        let centers = centers.to_device(device).to_kind(Kind::Double);
        crate::tensor_util::ensure_finite(&centers, "centers")?;
        let centers = centers.round().to_kind(Kind::Int64);
        let cx = centers.select(2, 0);
        let cy = centers.select(2, 1);
        let outside = cx
            .lt(0)
            .logical_or(&cx.ge(w))
            .logical_or(&cy.lt(0))
            .logical_or(&cy.ge(h));
        let bad = outside.nonzero();
        if bad.size()[0] > 0 {
            return Err(NetworkError::InputValue {
                name: "centers",
                reason: format!(
                    "anchor {} of frame {} lies outside the {w}x{h} map",
                    bad.int64_value(&[0, 1]),
                    bad.int64_value(&[0, 0])
                ),
            });
        }
        let half = window / 2;
        let offsets = Tensor::arange_start(-half, half + 1, (Kind::Int64, device));
        // [N, K, w, w] pixel coordinates: rows vary along dim 2, columns along dim 3.
        let xs = cx.view([n, k, 1, 1]) + offsets.view([1, 1, 1, window]);
        let ys = cy.view([n, k, 1, 1]) + offsets.view([1, 1, window, 1]);
        let xs = xs.expand([n, k, window, window], false);
        let ys = ys.expand([n, k, window, window], false);
        let valid = xs
            .ge(0)
            .logical_and(&xs.lt(w))
            .logical_and(&ys.ge(0))
            .logical_and(&ys.lt(h));
        let xs = xs.clamp(0, w - 1);
        let ys = ys.clamp(0, h - 1);
        let length = k * window * window;
        let index = (&ys * w + &xs).view([n, length]);
        let tokens = up.view([n, c, h * w]).permute([0, 2, 1]).gather(
            1,
            &index.unsqueeze(-1).expand([n, length, c], false),
            false,
        );
        let key_valid = valid.view([n, length]);
        let embedding = match geometry.filter(|_| self.attention.uses_distance_embedding()) {
            Some(g) => {
                let full = g.flatten(n, h, w, device)?;
                let flat = FlatGeometry {
                    points: full.points.gather(
                        1,
                        &index.unsqueeze(-1).expand([n, length, 3], false),
                        false,
                    ),
                    point_valid: full.point_valid.gather(1, &index, false),
                    anchors: full.anchors,
                    anchor_valid: full.anchor_valid,
                };
                self.embedding_for(Some(&flat))?
            }
            None => self.embedding_for(None)?,
        };
        let z = self
            .attention
            .forward(&tokens, embedding.as_ref(), Some(&key_valid))?;
        Ok(WindowFeatures {
            features: z.view([n, k, window, window, c]).permute([0, 1, 4, 2, 3]),
            valid,
            pixels: Tensor::stack(&[xs, ys], -1),
        })
    }

    /// The head and L2 normalisation over channels of an `[N, C, h, w]` map.
    pub(crate) fn describe(head: Option<&nn::Linear>, map: &Tensor) -> Tensor {
        let projected = match head {
            Some(head) => head
                .forward(&map.permute([0, 2, 3, 1]))
                .permute([0, 3, 1, 2]),
            None => return map.shallow_clone(),
        };
        let norm = projected
            .square()
            .sum_dim_intlist([1].as_slice(), true, Kind::Float)
            .clamp_min(1e-12)
            .sqrt();
        projected / norm
    }

    /// Descriptors of `F_i` (`[N, 128, h, w]`) for the anchor matching: the coarse head (a 1x1
    /// projection) followed by L2 normalisation over channels, or `F_i` itself when the
    /// projection is disabled.
    pub fn coarse_descriptors(&self, features: &Tensor) -> Result<Tensor> {
        ensure_shape(
            features,
            "features",
            &[None, Some(FEATURE_CHANNELS), None, None],
        )?;
        let map = features.to_device(self.device()).to_kind(Kind::Float);
        if let Some(host) = Self::describe_on_host(self.coarse_head.as_ref(), &map) {
            return Ok(host);
        }
        Ok(Self::describe(self.coarse_head.as_ref(), &map))
    }

    /// [`Self::describe`] on the host ([`crate::host_coarse`]) where nothing asks for a
    /// gradient, the map lives on the CPU and the head is a bias-free projection; `None`
    /// otherwise.
    pub(crate) fn describe_on_host(head: Option<&nn::Linear>, map: &Tensor) -> Option<Tensor> {
        let head = head.filter(|head| head.bs.is_none())?;
        if map.device() != Device::Cpu
            || head.ws.device() != Device::Cpu
            || tracks_gradient(map)
            || tracks_gradient(&head.ws)
        {
            return None;
        }
        let size = map.size();
        let [n, c, h, w] = <[i64; 4]>::try_from(size.as_slice()).ok()?;
        let d = head.ws.size()[0];
        let read =
            |t: &Tensor| Vec::<f32>::try_from(t.to_kind(Kind::Float).contiguous().view([-1]));
        let (features, weight) = (read(map).ok()?, read(&head.ws).ok()?);
        let [frames, channels, dim, cells] =
            [n, c, d, h * w].map(|v| usize::try_from(v).unwrap_or(0));
        let out = crate::host_coarse::coarse_descriptors(
            &features, &weight, frames, channels, dim, cells,
        )?;
        Some(Tensor::from_slice(&out).view([n, d, h, w]))
    }

    /// Descriptors of `Z_i` (`[N, 128, h, w]`, or window maps `[N, K, 128, w, w]`) for the
    /// pixel-level matching: the fine head and L2 normalisation, or `Z_i` itself.
    pub fn fine_descriptors(&self, fine: &Tensor) -> Result<Tensor> {
        let size = fine.size();
        let map = fine.to_device(self.device()).to_kind(Kind::Float);
        match size.len() {
            4 if size[1] == FEATURE_CHANNELS => Ok(Self::describe(self.fine_head.as_ref(), &map)),
            5 if size[2] == FEATURE_CHANNELS => {
                let flat = map.flatten(0, 1);
                let out = Self::describe(self.fine_head.as_ref(), &flat);
                let mut shape = size.clone();
                shape[2] = out.size()[1];
                Ok(out.view(shape.as_slice()))
            }
            _ => Err(NetworkError::InputShape {
                name: "fine",
                found: size,
                expected: "[N, 128, h, w] or [N, K, 128, w, w]".to_string(),
            }),
        }
    }

    /// The full forward pass over a clip: backbone, full-map attention and both descriptor
    /// sets. `geometry` lives on the `H/2 x W/2` grid.
    pub fn forward_t(
        &self,
        images: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
        train: bool,
    ) -> Result<NetworkOutput> {
        validate_images(images)?;
        let backbone = self.extract(images, train)?;
        let fine = self.refine(&backbone.features, geometry)?;
        let coarse_descriptors = self.coarse_descriptors(&backbone.features)?;
        let fine_descriptors = self.fine_descriptors(&fine)?;
        Ok(NetworkOutput {
            backbone,
            fine,
            coarse_descriptors,
            fine_descriptors,
        })
    }
}
