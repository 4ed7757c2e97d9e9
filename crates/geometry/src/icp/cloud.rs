//! Organized point clouds: one back-projected point per depth pixel, with normals from
//! the neighbours `step` pixels away.

use nalgebra::{Point3, Vector3};

use crate::{GeometryError, PinholeCamera};

/// The depth map of one camera as points on its pixel grid (`None` where depth is
/// invalid).
#[derive(Debug, Clone)]
pub struct OrganizedCloud {
    /// The camera the points were back-projected with.
    pub camera: PinholeCamera,
    points: Vec<Option<Point3<f64>>>,
}

impl OrganizedCloud {
    /// Back-projects `depth` (metres, row-major, `0` or non-finite invalid) with `camera`;
    /// a length that is not the camera's pixel count is [`GeometryError::LengthMismatch`].
    pub fn from_depth(camera: &PinholeCamera, depth: &[f32]) -> Result<Self, GeometryError> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        if depth.len() != w * h {
            return Err(GeometryError::LengthMismatch {
                what: "depth map",
                expected: w * h,
                found: depth.len(),
            });
        }
        let points = depth
            .iter()
            .enumerate()
            .map(|(k, &z)| {
                (z.is_finite() && z > 0.0)
                    .then(|| camera.backproject((k % w) as f64, (k / w) as f64, f64::from(z)))
            })
            .collect();
        Ok(Self {
            camera: *camera,
            points,
        })
    }

    /// Grid width.
    pub fn width(&self) -> usize {
        self.camera.width as usize
    }

    /// Grid height.
    pub fn height(&self) -> usize {
        self.camera.height as usize
    }

    /// The point at pixel `(u, v)`, if valid.
    pub fn point(&self, u: usize, v: usize) -> Option<Point3<f64>> {
        if u >= self.width() || v >= self.height() {
            return None;
        }
        self.points[v * self.width() + u]
    }

    /// The unit normal at `(u, v)` from the central differences to the neighbours `step`
    /// pixels away, `n = (P(u+s,v) - P(u-s,v)) x (P(u,v+s) - P(u,v-s))`, turned towards the
    /// camera; `None` where a neighbour is missing or the four points are degenerate.
    pub fn normal(&self, u: usize, v: usize, step: usize) -> Option<Vector3<f64>> {
        let step = step.max(1);
        let (u0, v0) = (u.checked_sub(step)?, v.checked_sub(step)?);
        let du = self.point(u + step, v)? - self.point(u0, v)?;
        let dv = self.point(u, v + step)? - self.point(u, v0)?;
        let n = du.cross(&dv);
        let norm = n.norm();
        // Degenerate (collinear or coincident neighbours), or NaN.
        if norm.is_nan() || norm <= 1e-12 * du.norm() * dv.norm() || norm == 0.0 {
            return None;
        }
        let n = n / norm;
        let p = self.point(u, v)?;
        Some(if n.dot(&p.coords) > 0.0 { -n } else { n })
    }

    /// The valid points of every `stride`-th pixel in both directions, with their pixels.
    pub fn sample(&self, stride: usize) -> Vec<([usize; 2], Point3<f64>)> {
        let stride = stride.max(1);
        let mut out = Vec::new();
        for v in (0..self.height()).step_by(stride) {
            for u in (0..self.width()).step_by(stride) {
                if let Some(p) = self.point(u, v) {
                    out.push(([u, v], p));
                }
            }
        }
        out
    }

    /// The pixel `x` (target-camera coordinates) projects to, rounded to the nearest.
    pub fn pixel_of(&self, x: &Point3<f64>) -> Option<(usize, usize)> {
        let p = self.camera.project(x)?;
        let (u, v) = (p.x.round(), p.y.round());
        let inside = u >= 0.0 && v >= 0.0 && u < self.width() as f64 && v < self.height() as f64;
        inside.then_some((u as usize, v as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn a_fronto_parallel_plane_has_the_optical_axis_as_normal() {
        let camera = PinholeCamera::new(100.0, 100.0, 15.5, 11.5, 32, 24).unwrap();
        let cloud = OrganizedCloud::from_depth(&camera, &vec![2.0; 32 * 24]).unwrap();
        for step in [1, 2, 4] {
            let n = cloud.normal(16, 12, step).unwrap();
            assert_relative_eq!(n, Vector3::new(0.0, 0.0, -1.0), epsilon = 1e-12);
        }
        assert!(cloud.normal(0, 12, 1).is_none(), "no left neighbour");
        assert_eq!(cloud.sample(4).len(), 8 * 6);
    }

    #[test]
    fn a_wrong_length_names_the_depth_map() {
        let camera = PinholeCamera::new(100.0, 100.0, 15.5, 11.5, 32, 24).unwrap();
        let err = OrganizedCloud::from_depth(&camera, &[1.0; 10]).unwrap_err();
        assert!(err.to_string().contains("depth map"), "{err}");
    }
}
