//! A static 3D kd-tree for nearest-neighbour queries.
//!
//! The tree is implicit: the points are permuted so that every range `[lo, hi)` with
//! more than `LEAF_SIZE` (8) points is split at `mid = (lo + hi) / 2` along the axis of
//! largest spread, with `points[lo..mid] <= points[mid] <= points[mid + 1..hi]` on that
//! axis. Building costs `O(n log n)` expected (quickselect per level), a query
//! `O(log n)` on well-spread data. No allocation happens during a query.

use nalgebra::Point3;

use crate::GeometryError;

/// Ranges of at most this many points are scanned linearly.
const LEAF_SIZE: usize = 8;

/// A kd-tree over a fixed set of 3D points.
#[derive(Debug, Clone)]
pub struct KdTree3 {
    /// The points, permuted into tree order.
    points: Vec<[f64; 3]>,
    /// `index[k]`: the input position of `points[k]`.
    index: Vec<usize>,
    /// `axis[mid]`: the split axis of the range whose median sits at `mid`.
    axis: Vec<u8>,
}

impl KdTree3 {
    /// Builds the tree; rejects an empty or non-finite point set.
    pub fn new(points: &[Point3<f64>]) -> Result<Self, GeometryError> {
        if points.is_empty() {
            return Err(GeometryError::EmptyInput {
                what: "kd-tree points",
            });
        }
        if let Some(index) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(GeometryError::NonFiniteAt {
                what: "kd-tree points",
                index,
            });
        }
        let mut items: Vec<([f64; 3], usize)> = points
            .iter()
            .enumerate()
            .map(|(k, p)| ([p.x, p.y, p.z], k))
            .collect();
        let mut axis = vec![0u8; items.len()];
        build(&mut items, 0, &mut axis);
        Ok(Self {
            points: items.iter().map(|(p, _)| *p).collect(),
            index: items.iter().map(|(_, k)| *k).collect(),
            axis,
        })
    }

    /// The number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always false: an empty tree cannot be built.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The input position of the nearest point to `query` and its Euclidean distance.
    /// Ties go to whichever point the search meets first.
    pub fn nearest(&self, query: &Point3<f64>) -> (usize, f64) {
        let q = [query.x, query.y, query.z];
        let mut best = (0usize, f64::INFINITY);
        self.search(&q, 0, self.points.len(), &mut best);
        (self.index[best.0], best.1.sqrt())
    }

    fn search(&self, q: &[f64; 3], lo: usize, hi: usize, best: &mut (usize, f64)) {
        if hi - lo <= LEAF_SIZE {
            for k in lo..hi {
                let d = dist2(q, &self.points[k]);
                if d < best.1 {
                    *best = (k, d);
                }
            }
            return;
        }
        let mid = (lo + hi) / 2;
        let ax = self.axis[mid] as usize;
        let d = dist2(q, &self.points[mid]);
        if d < best.1 {
            *best = (mid, d);
        }
        let diff = q[ax] - self.points[mid][ax];
        let (near, far) = if diff < 0.0 {
            ((lo, mid), (mid + 1, hi))
        } else {
            ((mid + 1, hi), (lo, mid))
        };
        self.search(q, near.0, near.1, best);
        // The far side can only hold a closer point if the splitting plane is closer.
        if diff * diff < best.1 {
            self.search(q, far.0, far.1, best);
        }
    }
}

fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

/// Orders `items` (which sit at `offset..offset + items.len()` of the whole tree) into
/// tree order, recording each range's split axis at its median.
fn build(items: &mut [([f64; 3], usize)], offset: usize, axis: &mut [u8]) {
    let n = items.len();
    if n <= LEAF_SIZE {
        return;
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in items.iter() {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let ax = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    // Same median as the query's `(lo + hi) / 2` of the global range.
    let mid = n / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0[ax].total_cmp(&b.0[ax]));
    axis[offset + mid] = ax as u8;
    let (left, rest) = items.split_at_mut(mid);
    build(left, offset, axis);
    build(&mut rest[1..], offset + mid + 1, axis);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute(points: &[Point3<f64>], q: &Point3<f64>) -> f64 {
        points
            .iter()
            .map(|p| (p - q).norm())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn matches_brute_force_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n in [1, 5, 9, 100, 1000] {
            let points: Vec<Point3<f64>> = (0..n)
                .map(|_| Point3::new(rng.random(), 3.0 * rng.random::<f64>(), rng.random()))
                .collect();
            let tree = KdTree3::new(&points).unwrap();
            assert_eq!(tree.len(), n);
            for _ in 0..200 {
                let q = Point3::new(
                    rng.random_range(-0.5..1.5),
                    rng.random_range(-0.5..3.5),
                    rng.random_range(-0.5..1.5),
                );
                let (k, d) = tree.nearest(&q);
                approx::assert_relative_eq!(d, brute(&points, &q), epsilon = 1e-12);
                approx::assert_relative_eq!((points[k] - q).norm(), d, epsilon = 1e-12);
            }
        }
    }

    #[test]
    fn handles_duplicate_points() {
        let points = vec![Point3::new(1.0, 2.0, 3.0); 50];
        let tree = KdTree3::new(&points).unwrap();
        let (_, d) = tree.nearest(&Point3::new(1.0, 2.0, 4.0));
        approx::assert_relative_eq!(d, 1.0);
    }

    #[test]
    fn rejects_empty_and_nan() {
        assert!(matches!(
            KdTree3::new(&[]),
            Err(GeometryError::EmptyInput { .. })
        ));
        let pts = [Point3::new(0.0, 0.0, 0.0), Point3::new(f64::NAN, 0.0, 0.0)];
        assert!(matches!(
            KdTree3::new(&pts),
            Err(GeometryError::NonFiniteAt { index: 1, .. })
        ));
    }
}
