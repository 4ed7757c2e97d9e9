//! RGB-D frame, clip and pair types.

use anchorreg_geometry::{PinholeCamera, Se3};

/// One RGB-D frame: 8-bit RGB colour and metric depth in register, on the same pixel
/// grid, described by one pinhole camera.
#[derive(Debug, Clone)]
pub struct RgbdFrame {
    /// Row-major RGB, `3 * width * height` bytes.
    pub color: Vec<u8>,
    /// Row-major depth in metres, `width * height`; `0.0` marks an invalid pixel.
    pub depth: Vec<f32>,
    /// Intrinsics of both images (they share the grid).
    pub camera: PinholeCamera,
    /// Camera-to-world pose `T_wc`, where the dataset has one.
    pub pose: Option<Se3>,
    /// Timestamp in seconds, or the frame index where the dataset has no clock.
    pub timestamp: f64,
    /// A name for messages and outputs (usually the colour file's stem).
    pub name: String,
}

impl RgbdFrame {
    /// Ground-truth `T_ij` from this frame (`i`) to `target` (`j`), mapping camera-`i`
    /// points into camera `j`, where both frames have poses.
    pub fn ground_truth_to(&self, target: &RgbdFrame) -> Option<Se3> {
        Some(Se3::relative(self.pose.as_ref()?, target.pose.as_ref()?))
    }

    /// Image width in pixels.
    pub fn width(&self) -> usize {
        self.camera.width as usize
    }

    /// Image height in pixels.
    pub fn height(&self) -> usize {
        self.camera.height as usize
    }

    /// Depth at pixel `(u, v)` in metres (`0.0` where invalid).
    pub fn depth_at(&self, u: usize, v: usize) -> f32 {
        self.depth[v * self.width() + u]
    }
}

/// A clip of frames from one sequence (the training unit: N views a fixed gap apart).
#[derive(Debug, Clone)]
pub struct Clip {
    /// The frames, in temporal order.
    pub frames: Vec<RgbdFrame>,
}

/// Two frames to register. The relative pose of the pair maps camera-`i` points into
/// camera `j`: `T_ij = inv(T_wc_j) * T_wc_i`.
#[derive(Debug, Clone)]
pub struct FramePair {
    /// The source frame `i`.
    pub source: RgbdFrame,
    /// The target frame `j`.
    pub target: RgbdFrame,
}

impl FramePair {
    /// Ground-truth `T_ij` where both frames have poses.
    pub fn ground_truth(&self) -> Option<Se3> {
        self.source.ground_truth_to(&self.target)
    }
}
