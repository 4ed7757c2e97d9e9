//! The pinhole camera: projection with its Jacobian, back-projection of pixels and of
//! whole depth maps, and intrinsics updates for crops and resizes.
//!
//! Pixel convention: pixel centres sit at integer coordinates, so pixel `(u, v)` covers
//! `[u - 0.5, u + 0.5) x [v - 0.5, v + 0.5)` and the image spans
//! `[-0.5, width - 0.5) x [-0.5, height - 0.5)`. Cropping at offset `(x0, y0)` maps
//! `c -> c - x0`; resizing by `s` maps image edges to image edges, so
//! `f -> s f` and `c -> (c + 0.5) s - 0.5`.

use nalgebra::{Matrix2x3, Matrix3, Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::GeometryError;

/// Pinhole intrinsics of an image of `width x height` pixels. Pixel centres sit at
/// integer coordinates: pixel `(u, v)` covers `[u - 0.5, u + 0.5)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x, in pixels.
    pub cx: f64,
    /// Principal point y, in pixels.
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl PinholeCamera {
    /// Builds a camera, rejecting non-finite or non-positive focal lengths and empty images.
    pub fn new(
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        width: u32,
        height: u32,
    ) -> Result<Self, GeometryError> {
        if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite { what: "intrinsics" });
        }
        if fx <= 0.0 || fy <= 0.0 {
            return Err(GeometryError::InvalidIntrinsics {
                reason: format!("focal lengths must be positive, got fx={fx}, fy={fy}"),
            });
        }
        if width == 0 || height == 0 {
            return Err(GeometryError::InvalidIntrinsics {
                reason: format!("empty image size {width}x{height}"),
            });
        }
        Ok(Self {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        })
    }

    /// The calibration matrix `K`.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a camera-frame point to pixel coordinates; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(Point2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }

    /// Back-projects pixel `(u, v)` at depth `z` (metres along the optical axis).
    pub fn backproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        Point3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }

    /// The inverse calibration matrix `K^-1`.
    pub fn k_inverse(&self) -> Matrix3<f64> {
        Matrix3::new(
            1.0 / self.fx,
            0.0,
            -self.cx / self.fx,
            0.0,
            1.0 / self.fy,
            -self.cy / self.fy,
            0.0,
            0.0,
            1.0,
        )
    }

    /// Projects a camera-frame point and returns the 2x3 Jacobian
    /// `d(u, v)/d(x, y, z) = [[fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2]]`;
    /// `None` for `z <= 0`.
    pub fn project_with_jacobian(&self, p: &Point3<f64>) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        if p.z <= 0.0 {
            return None;
        }
        let iz = 1.0 / p.z;
        let u = Point2::new(self.fx * p.x * iz + self.cx, self.fy * p.y * iz + self.cy);
        let j = Matrix2x3::new(
            self.fx * iz,
            0.0,
            -self.fx * p.x * iz * iz,
            0.0,
            self.fy * iz,
            -self.fy * p.y * iz * iz,
        );
        Some((u, j))
    }

    /// Whether a pixel coordinate lies inside the image
    /// (`-0.5 <= u < width - 0.5`, same for `v`).
    pub fn contains(&self, uv: &Point2<f64>) -> bool {
        uv.x >= -0.5
            && uv.x < self.width as f64 - 0.5
            && uv.y >= -0.5
            && uv.y < self.height as f64 - 0.5
    }

    /// Back-projects a whole depth map (row-major, `width * height` values in metres).
    /// Zero, negative and non-finite depths are invalid and skipped; the result lists the
    /// valid pixels in row-major order with their camera-frame points.
    pub fn backproject_depth(&self, depth: &[f32]) -> Result<DepthPoints, GeometryError> {
        let (w, h) = (self.width as usize, self.height as usize);
        if depth.len() != w * h {
            return Err(GeometryError::LengthMismatch {
                what: "depth map",
                expected: w * h,
                found: depth.len(),
            });
        }
        let mut out = DepthPoints::default();
        let (ifx, ify) = (1.0 / self.fx, 1.0 / self.fy);
        for v in 0..h {
            let yn = (v as f64 - self.cy) * ify;
            let row = &depth[v * w..(v + 1) * w];
            for (u, &d) in row.iter().enumerate() {
                if !(d.is_finite() && d > 0.0) {
                    continue;
                }
                let z = f64::from(d);
                let xn = (u as f64 - self.cx) * ifx;
                out.points.push(Point3::new(xn * z, yn * z, z));
                out.pixels.push([u as u32, v as u32]);
            }
        }
        Ok(out)
    }

    /// The intrinsics of the crop `[x0, x0 + width) x [y0, y0 + height)` (in pixels):
    /// `c -> c - x0`, focal lengths unchanged. The crop must lie inside the image.
    pub fn crop(&self, x0: u32, y0: u32, width: u32, height: u32) -> Result<Self, GeometryError> {
        if width == 0
            || height == 0
            || u64::from(x0) + u64::from(width) > u64::from(self.width)
            || u64::from(y0) + u64::from(height) > u64::from(self.height)
        {
            return Err(GeometryError::InvalidIntrinsics {
                reason: format!(
                    "crop {width}x{height} at ({x0}, {y0}) does not fit in {}x{}",
                    self.width, self.height
                ),
            });
        }
        Self::new(
            self.fx,
            self.fy,
            self.cx - f64::from(x0),
            self.cy - f64::from(y0),
            width,
            height,
        )
    }

    /// The intrinsics after resizing the image to `width x height`, with the scales
    /// `s_x = width / self.width`, `s_y = height / self.height`:
    /// `f -> s f`, `c -> (c + 0.5) s - 0.5` (image edges map to image edges).
    pub fn resize(&self, width: u32, height: u32) -> Result<Self, GeometryError> {
        if width == 0 || height == 0 {
            return Err(GeometryError::InvalidIntrinsics {
                reason: format!("cannot resize to an empty image {width}x{height}"),
            });
        }
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Self::new(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        )
    }

    /// The intrinsics after scaling the image by `s` (the new size is
    /// `round(s * width) x round(s * height)`; the intrinsics use exactly `s`).
    pub fn scale(&self, s: f64) -> Result<Self, GeometryError> {
        if !(s.is_finite() && s > 0.0) {
            return Err(GeometryError::InvalidValue {
                what: "image scale",
                value: s,
                reason: "must be finite and positive",
            });
        }
        let width = (f64::from(self.width) * s).round() as u32;
        let height = (f64::from(self.height) * s).round() as u32;
        if width == 0 || height == 0 {
            return Err(GeometryError::InvalidIntrinsics {
                reason: format!("scale {s} leaves an empty image"),
            });
        }
        Self::new(
            self.fx * s,
            self.fy * s,
            (self.cx + 0.5) * s - 0.5,
            (self.cy + 0.5) * s - 0.5,
            width,
            height,
        )
    }
}

/// The valid pixels of a depth map and their camera-frame points, in row-major order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DepthPoints {
    /// Camera-frame points in metres.
    pub points: Vec<Point3<f64>>,
    /// Their pixels `[u, v]` (column, row).
    pub pixels: Vec<[u32; 2]>,
}

impl DepthPoints {
    /// The number of valid pixels.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether no pixel was valid.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numdiff::jacobian;
    use approx::assert_relative_eq;
    use nalgebra::DMatrix;

    fn cam() -> PinholeCamera {
        PinholeCamera::new(525.0, 520.0, 319.5, 239.5, 640, 480).unwrap()
    }

    #[test]
    fn project_backproject_round_trip_and_k_inverse() {
        let c = cam();
        let p = Point3::new(0.3, -0.2, 2.5);
        let uv = c.project(&p).unwrap();
        assert_relative_eq!(c.backproject(uv.x, uv.y, p.z), p, epsilon = 1e-12);
        assert_relative_eq!(
            c.k_matrix() * c.k_inverse(),
            Matrix3::identity(),
            epsilon = 1e-15
        );
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn projection_jacobian_matches_finite_differences() {
        let c = cam();
        for p in [Point3::new(0.3, -0.2, 2.5), Point3::new(-1.0, 0.7, 0.4)] {
            let (_, j) = c.project_with_jacobian(&p).unwrap();
            let fd = jacobian(
                |x| {
                    let uv = c.project(&Point3::new(x[0], x[1], x[2])).unwrap();
                    vec![uv.x, uv.y]
                },
                p.coords.as_slice(),
                1e-6,
            );
            assert_relative_eq!(
                DMatrix::from_column_slice(2, 3, j.as_slice()),
                fd,
                epsilon = 1e-5
            );
        }
    }

    #[test]
    fn depth_map_back_projection_skips_invalid_pixels() {
        let c = PinholeCamera::new(2.0, 2.0, 1.0, 0.5, 3, 2).unwrap();
        let depth = [1.0, 0.0, 2.0, f32::NAN, -1.0, 4.0];
        let pts = c.backproject_depth(&depth).unwrap();
        assert_eq!(pts.pixels, vec![[0, 0], [2, 0], [2, 1]]);
        for (p, px) in pts.points.iter().zip(&pts.pixels) {
            let uv = c.project(p).unwrap();
            assert_relative_eq!(uv.x, f64::from(px[0]), epsilon = 1e-12);
            assert_relative_eq!(uv.y, f64::from(px[1]), epsilon = 1e-12);
        }
        assert_relative_eq!(pts.points[2].z, 4.0);
        assert!(matches!(
            c.backproject_depth(&depth[..5]),
            Err(GeometryError::LengthMismatch {
                expected: 6,
                found: 5,
                ..
            })
        ));
    }

    #[test]
    fn crop_shifts_the_principal_point() {
        let c = cam();
        let cropped = c.crop(100, 50, 200, 100).unwrap();
        let p = Point3::new(0.1, 0.05, 2.0);
        let a = c.project(&p).unwrap();
        let b = cropped.project(&p).unwrap();
        assert_relative_eq!(b.x, a.x - 100.0, epsilon = 1e-12);
        assert_relative_eq!(b.y, a.y - 50.0, epsilon = 1e-12);
        assert!(c.crop(600, 0, 100, 10).is_err());
        assert!(c.crop(0, 0, 0, 10).is_err());
    }

    #[test]
    fn resize_maps_image_edges_to_image_edges() {
        let c = cam();
        let half = c.resize(320, 240).unwrap();
        assert_relative_eq!(half.cx, 159.5, epsilon = 1e-12);
        assert_relative_eq!(half.fx, 262.5, epsilon = 1e-12);
        // The left image edge u = -0.5 stays at -0.5 and the right edge at width - 0.5.
        let p_left = c.backproject(-0.5, 0.0, 1.0);
        let p_right = c.backproject(639.5, 0.0, 1.0);
        assert_relative_eq!(half.project(&p_left).unwrap().x, -0.5, epsilon = 1e-12);
        assert_relative_eq!(half.project(&p_right).unwrap().x, 319.5, epsilon = 1e-12);
        let scaled = c.scale(0.5).unwrap();
        assert_relative_eq!(scaled.cx, half.cx, epsilon = 1e-12);
        assert_eq!((scaled.width, scaled.height), (320, 240));
        assert!(c.scale(0.0).is_err());
        assert!(c.scale(f64::NAN).is_err());
        assert!(c.resize(0, 10).is_err());
        assert!(c.contains(&Point2::new(-0.5, 479.4)));
        assert!(!c.contains(&Point2::new(639.5, 0.0)));
    }
}
