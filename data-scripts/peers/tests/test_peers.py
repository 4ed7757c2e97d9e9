"""Self-checks of the peers: preprocessing conventions, Kabsch / RANSAC, metrics, and the
pose direction of every method on a real pair (the repository's samples)."""

import unittest
from pathlib import Path

import numpy as np

from peers import data, metrics
from peers.data import Frame
from peers.methods import METHODS, PeerFailure, backproject, kabsch, ransac_rigid

SHARED = Path(__file__).resolve().parents[3] / "data" / "samples"


def random_pose(rng, angle=0.3, shift=0.5):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t = np.eye(4)
    t[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    t[:3, 3] = rng.uniform(-shift, shift, 3)
    return t


class Preprocess(unittest.TestCase):
    def test_intrinsics_follow_pixel_centres(self):
        rng = np.random.default_rng(1)
        color = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 8.0, (480, 640))
        c, d, K = data.preprocess(color, depth, (570.0, 571.0, 320.0, 240.0), 128, 6.0)
        s = 128 / 480
        self.assertEqual(c.shape, (128, 128, 3))
        self.assertAlmostEqual(K[0, 0], 570.0 * s)
        self.assertAlmostEqual(K[0, 2], s * (320.0 - 80 + 0.5) - 0.5)
        self.assertAlmostEqual(K[1, 2], s * (240.0 + 0.5) - 0.5)
        # Depth is nearest neighbour: every kept value is a source value, none above 6 m.
        kept = d[d > 0]
        self.assertTrue(np.all(kept <= 6.0))
        self.assertTrue(np.all(np.isin(kept, depth.astype(np.float32))))
        # Output pixel (x, y) samples source pixel floor(3.75 x + 80 + 1.375 + 0.5).
        sx = int(np.floor(3.75 * 5 + 80 + 0.5 * 3.75 - 0.5 + 0.5))
        sy = int(np.floor(3.75 * 7 + 0.5 * 3.75 - 0.5 + 0.5))
        v = np.float32(depth[sy, sx])
        self.assertEqual(d[7, 5], v if v <= 6.0 else 0.0)

    def test_area_filter_averages_blocks(self):
        color = np.repeat(np.arange(16, dtype=np.uint8).reshape(4, 4, 1) * 10, 3, axis=2)
        c, _, _ = data.preprocess(color, np.ones((4, 4)), (1.0, 1.0, 1.5, 1.5), 2, 6.0)
        self.assertEqual(c[0, 0, 0], round((0 + 10 + 40 + 50) / 4))
        self.assertEqual(c[1, 1, 1], round((100 + 110 + 140 + 150) / 4))

    def test_ground_truth_interpolated_as_the_projects_loader(self):
        # Rows at 1.00 and 1.01 s: x 0 -> 1 m, yaw 0 -> 0.1 rad; a gap to 1.05 s.
        def row(t, x, yaw):
            return (t, [str(x), "0", "0", "0", "0", str(np.sin(yaw / 2)), str(np.cos(yaw / 2))])

        gt = [row(1.00, 0.0, 0.0), row(1.01, 1.0, 0.1), row(1.05, 2.0, 0.2)]
        times = [t for t, _ in gt]
        rows = np.array([list(map(float, v)) for _, v in gt])
        pose = data._pose_at(times, rows, 1.003)
        self.assertAlmostEqual(pose[0, 3], 0.3)
        self.assertAlmostEqual(np.arctan2(pose[1, 0], pose[0, 0]), 0.03)
        # Rows 40 ms apart: the nearest within 20 ms; none beyond the window.
        self.assertAlmostEqual(data._pose_at(times, rows, 1.045)[0, 3], 2.0)
        self.assertAlmostEqual(data._pose_at(times, rows, 1.06)[0, 3], 2.0)
        self.assertIsNone(data._pose_at(times, rows, 1.08))

    def test_pairs(self):
        self.assertEqual(data.urr_pairs(7, 3), [(0, 3), (3, 6)])
        self.assertEqual(data.sliding_pairs(5, 3), [(0, 3), (1, 4)])


class Registration(unittest.TestCase):
    def test_kabsch_recovers_pose(self):
        rng = np.random.default_rng(2)
        t = random_pose(rng)
        src = rng.normal(size=(50, 3))
        est = kabsch(src, src @ t[:3, :3].T + t[:3, 3])
        np.testing.assert_allclose(est, t, atol=1e-9)

    def test_ransac_rejects_outliers(self):
        rng = np.random.default_rng(3)
        t = random_pose(rng)
        src = rng.uniform(-2, 2, size=(200, 3))
        dst = src @ t[:3, :3].T + t[:3, 3] + rng.normal(scale=0.005, size=(200, 3))
        dst[:80] = rng.uniform(-2, 2, size=(80, 3))  # 40 % outliers
        est, mask = ransac_rigid(src, dst, 0.05, 500, seed=0)
        self.assertGreaterEqual(mask[80:].sum(), 115)
        self.assertLess(metrics.pose_errors(est, t)[0], 0.5)
        with self.assertRaises(PeerFailure):
            ransac_rigid(src[:2], dst[:2])


class Metrics(unittest.TestCase):
    def test_pose_errors(self):
        rng = np.random.default_rng(4)
        t = random_pose(rng, angle=0.0, shift=0.0)
        t2 = random_pose(np.random.default_rng(5), angle=np.radians(30), shift=0.0)
        self.assertAlmostEqual(metrics.pose_errors(t2, t)[0], 30.0, places=6)
        t3 = np.eye(4)
        t3[:3, 3] = [0.03, 0.04, 0]
        self.assertAlmostEqual(metrics.pose_errors(t3, np.eye(4))[1], 5.0)

    def test_summary_and_correspondences(self):
        s = metrics.summarize([1.0, 5.0, 7.0, 20.0], [5.0, 10.0, 25.0])
        self.assertEqual(s["median"], 6.0)
        self.assertEqual([a["percent"] for a in s["accuracy"]], [50.0, 75.0, 100.0])
        K = np.array([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]])
        src = np.array([[0.0, 0, 1], [0.1, 0, 1], [0, 0, 1]])
        dst = src.copy()
        dst[1, 0] += 0.03  # 3 cm, 3 px at 1 m with f = 100
        dst[2] = [0, 0, -1]  # behind the camera: 2D outlier
        c = metrics.correspondence_errors(src, dst, np.array([3.0, 2.0, 1.0]), np.eye(4), K, 2)
        self.assertEqual(c["evaluated"], 2)
        self.assertEqual([a["percent"] for a in c["error_3d_cm"]["accuracy"]], [50.0, 100.0, 100.0])
        self.assertEqual([a["percent"] for a in c["error_2d_px"]["accuracy"]], [50.0, 50.0, 100.0])
        c3 = metrics.correspondence_errors(src, dst, np.array([3.0, 2.0, 1.0]), np.eye(4), K, 3)
        self.assertEqual(c3["behind_camera"], 1)
        self.assertAlmostEqual(c3["error_2d_px"]["accuracy"][2]["percent"], 200 / 3)

    def test_chamfer_and_pooled_inliers(self):
        a = np.array([[0.0, 0, 1], [1.0, 0, 1]])
        t = np.eye(4)
        t[0, 3] = 0.1
        self.assertAlmostEqual(metrics.aligned_chamfer_m(a, a, np.eye(4)), 0.0)
        self.assertAlmostEqual(metrics.aligned_chamfer_m(a, a, t), 0.1)

        def rec(n, p3, failed=False):
            acc = [{"threshold": 1.0, "percent": p3}] * 3
            c = {"evaluated": n, "error_3d_cm": {"accuracy": acc}, "error_2d_px": None}
            return {"error": {"rotation_deg": 1.0, "translation_cm": 2.0}, "chamfer_m": None,
                    "seconds": 0.1, "failed": failed, "correspondences": c if n else None}

        s = metrics.summarize_method("m", [rec(100, 50.0), rec(300, 10.0), rec(0, 0, True)])
        self.assertAlmostEqual(s["inliers_3d_percent"][0], 20.0)
        self.assertIsNone(s["inliers_2d_percent"])
        self.assertEqual((s["failures"], s["pairs_with_correspondences"]), (1, 2))

    def test_backprojection_inverts_projection(self):
        K = np.array([[150.0, 0, 63.5], [0, 151.0, 64.2], [0, 0, 1]])
        uv = np.array([[0.0, 0.0], [12.3, 99.9]])
        x = backproject(K, uv, np.array([2.0, 0.7]))
        np.testing.assert_allclose(metrics.project(K, x), uv, atol=1e-12)


class Config:
    size, max_depth, ratio, ransac_threshold, ransac_iterations = 128, 6.0, 0.8, 0.05, 2000
    voxel, fpfh_iterations, odometry_depth_diff, seed = 0.05, 100000, 0.07, 0


@unittest.skipUnless((SHARED / "sun3d-office-fragment").is_dir(), "sample data missing")
class RealPairDirection(unittest.TestCase):
    """On a real pair 10 frames apart, every method must land closer to T_ij than to its
    inverse (a wrong direction doubles the error of a ~15 cm motion)."""

    @classmethod
    def setUpClass(cls):
        seq = data.open_sequence(SHARED / "sun3d-office-fragment")
        cls.fi = data.load_frame(seq, 0, 128, 6.0)
        cls.fj = data.load_frame(seq, 10, 128, 6.0)
        cls.gt = metrics.relative_pose(cls.fi.pose, cls.fj.pose)

    def test_methods_estimate_t_ij(self):
        for name in ("sift_ransac", "fpfh_ransac_icp", "rgbd_odometry"):
            with self.subTest(method=name):
                est = METHODS[name](self.fi, self.fj, Config)
                forward = metrics.pose_errors(est.pose, self.gt)[1]
                backward = metrics.pose_errors(est.pose, np.linalg.inv(self.gt))[1]
                self.assertLess(forward, 0.5 * backward)
                self.assertLess(forward, 0.5 * np.linalg.norm(self.gt[:3, 3]) * 100)

    def test_gt_pose_direction(self):
        # Depth of frame i moved by T_ij must match frame j's depth where it lands.
        v, u = np.nonzero(self.fi.depth > 0)
        x = backproject(self.fi.K, np.stack([u, v], 1).astype(float), self.fi.depth[v, u])

        def residual(t):
            uv = metrics.project(self.fj.K, x @ t[:3, :3].T + t[:3, 3])
            z = (x @ t[:3, :3].T + t[:3, 3])[:, 2]
            p = np.floor(uv + 0.5)
            ok = np.isfinite(p).all(1) & (p >= 0).all(1) & (p < 128).all(1)
            p = p[ok].astype(int)
            dj = self.fj.depth[p[:, 1], p[:, 0]]
            return np.median(np.abs(dj[dj > 0] - z[ok][dj > 0]))

        self.assertLess(residual(self.gt), 0.5 * residual(np.linalg.inv(self.gt)))


if __name__ == "__main__":
    unittest.main()
