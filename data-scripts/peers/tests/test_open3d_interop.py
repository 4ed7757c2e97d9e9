"""Open3D reads what anchorreg writes: the aligned-cloud PLY, the Redwood `.log`
trajectory (camera-to-world, the same poses as the TUM file beside it), and intrinsics in
Open3D's own JSON layout, which `anchorreg register` must accept.

Optional: needs the peers' environment (open3d) and a release build of the `anchorreg`
binary (`cargo build --release -p anchorreg-cli`, which `cargo xtask demo` also makes);
skipped otherwise. Run with `data-scripts/peers/run.sh --test`.
"""

import json
import shutil
import subprocess
import tempfile
import unittest
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
BINARY = ROOT / "target" / "release" / "anchorreg"
TUM = ROOT / "data" / "samples" / "tum-fr1-xyz-10"
SUN3D = ROOT / "data" / "samples" / "sun3d-office-fragment"

try:
    import open3d as o3d
except ImportError:  # the peers' environment is optional
    o3d = None


def quaternion_matrix(qx, qy, qz, qw):
    x, y, z, w = qx, qy, qz, qw
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def read_tum(path):
    poses = []
    for line in Path(path).read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        t, tx, ty, tz, qx, qy, qz, qw = map(float, line.split())
        pose = np.eye(4)
        pose[:3, :3] = quaternion_matrix(qx, qy, qz, qw)
        pose[:3, 3] = [tx, ty, tz]
        poses.append(pose)
    return poses


def anchorreg(*args):
    return subprocess.run(
        [str(BINARY), *args], cwd=ROOT, capture_output=True, text=True, timeout=600
    )


@unittest.skipUnless(o3d is not None, "open3d missing (the peers' environment)")
@unittest.skipUnless(BINARY.is_file(), "no release build of anchorreg")
class Open3dReadsOurFiles(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.dir = Path(tempfile.mkdtemp(prefix="anchorreg-open3d-"))

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.dir, ignore_errors=True)

    def test_the_log_trajectory_is_the_tum_trajectory(self):
        tum, log = self.dir / "trajectory.txt", self.dir / "trajectory.log"
        run = anchorreg(
            "register", "--dataset", str(TUM), "--layout", "tum", "--sequence",
            "--end", "4", "--trajectory", str(tum), "--trajectory-log", str(log),
            "--device", "cpu",
        )
        self.assertEqual(run.returncode, 0, run.stderr)
        trajectory = o3d.io.read_pinhole_camera_trajectory(str(log))
        # Open3D keeps the inverse of each camera-to-world pose as the extrinsic.
        ours = [np.linalg.inv(p.extrinsic) for p in trajectory.parameters]
        expected = read_tum(tum)
        self.assertEqual(len(ours), 4)
        for a, b in zip(ours, expected):
            np.testing.assert_allclose(a, b, atol=1e-5)

    def test_open3d_intrinsics_json_is_accepted_and_the_ply_reads_back(self):
        # Open3D writes its own PinholeCameraIntrinsic JSON: the SUN3D sample's camera.
        k = np.loadtxt(SUN3D / "camera-intrinsics.txt")
        camera = o3d.camera.PinholeCameraIntrinsic(640, 480, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
        intrinsics = self.dir / "camera.json"
        o3d.io.write_pinhole_camera_intrinsic(str(intrinsics), camera)
        frames = sorted(SUN3D.glob("frame-*.color.png"))
        a, b = frames[0], frames[10]
        ply, report = self.dir / "aligned.ply", self.dir / "report.json"
        run = anchorreg(
            "register",
            "--source-color", str(a), "--source-depth", str(a).replace("color", "depth"),
            "--target-color", str(b), "--target-depth", str(b).replace("color", "depth"),
            "--intrinsics", str(intrinsics), "--ply", str(ply), "--out", str(report),
            "--device", "cpu",
        )
        self.assertEqual(run.returncode, 0, run.stderr)
        self.assertEqual(json.loads(report.read_text())["status"], "ok")
        cloud = o3d.io.read_point_cloud(str(ply))
        self.assertGreater(len(cloud.points), 1000)
        self.assertTrue(cloud.has_colors())
        self.assertTrue(np.isfinite(np.asarray(cloud.points)).all())


if __name__ == "__main__":
    unittest.main()
