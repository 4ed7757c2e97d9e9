"""The classical peers: each maps a preprocessed frame pair (i, j) to an estimate of
T_ij (camera-i points into camera j) and, where the method has them, 3D correspondences.

Owns: back-projection, Kabsch and 3-point RANSAC (numpy), SIFT + ratio test + RANSAC
(OpenCV), FPFH + feature RANSAC + point-to-plane ICP (Open3D), Open3D's hybrid RGB-D
odometry, and the identity reference. A method that cannot produce a pose raises
`PeerFailure`; the runner then reports the identity and a failure flag.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .data import Frame


class PeerFailure(Exception):
    """The method produced no pose for this pair (reason in the message)."""


@dataclass
class Estimate:
    """T_ij plus optional correspondences (src in camera i, dst in camera j, metres) with
    a confidence each (higher = more confident)."""

    pose: np.ndarray
    src: np.ndarray | None = None
    dst: np.ndarray | None = None
    conf: np.ndarray | None = None
    confidence: float = 0.0  # the method's pose confidence (inlier fraction / fitness)
    info: dict = field(default_factory=dict)


def backproject(K: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Pixel (u, v) (integer = pixel centre) at depth z -> camera point (N, 3)."""
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def depth_cloud(frame: Frame) -> np.ndarray:
    """All valid depth pixels of a frame as camera points (N, 3)."""
    v, u = np.nonzero(frame.depth > 0)
    return backproject(frame.K, np.stack([u, v], 1).astype(np.float64), frame.depth[v, u])


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Batched least-squares rigid transform with dst ~ R src + t.

    src, dst: (..., N, 3). Returns (..., 4, 4); reflections are fixed by the sign of
    det(V U^T).
    """
    cs, cd = src.mean(-2, keepdims=True), dst.mean(-2, keepdims=True)
    h = np.swapaxes(src - cs, -1, -2) @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.broadcast_to(np.eye(3), h.shape).copy()
    fix[..., 2, 2] = d
    r = np.swapaxes(vt, -1, -2) @ fix @ np.swapaxes(u, -1, -2)
    t = cd[..., 0, :] - (r @ cs[..., 0, :, None])[..., 0]
    out = np.zeros(h.shape[:-2] + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def ransac_rigid(src, dst, threshold=0.05, iterations=2000, seed=0, refine_rounds=3):
    """3-point RANSAC on 3D correspondences, then Kabsch on the inliers (repeated while
    the inlier set changes, at most `refine_rounds` times). Returns (T, inlier mask)."""
    n = len(src)
    if n < 3:
        raise PeerFailure(f"{n} correspondences with depth, need 3")
    rng = np.random.default_rng(seed)
    # Three distinct indices per hypothesis.
    idx = np.argsort(rng.random((iterations, n)), axis=1)[:, :3] if n <= 64 else \
        _distinct_triples(rng, n, iterations)
    hyp = kabsch(src[idx], dst[idx])
    moved = np.einsum("kab,nb->kna", hyp[:, :3, :3], src) + hyp[:, None, :3, 3]
    inl = np.linalg.norm(moved - dst[None], axis=2) <= threshold
    best = int(np.argmax(inl.sum(1)))
    mask = inl[best]
    if mask.sum() < 3:
        raise PeerFailure(f"best hypothesis has {int(mask.sum())} inliers")
    pose = hyp[best]
    for _ in range(refine_rounds):
        pose = kabsch(src[mask], dst[mask])
        new = np.linalg.norm(src @ pose[:3, :3].T + pose[:3, 3] - dst, axis=1) <= threshold
        if new.sum() < 3 or np.array_equal(new, mask):
            break
        mask = new
    return pose, mask


def _distinct_triples(rng, n, k):
    a = rng.integers(0, n, k)
    b = (a + rng.integers(1, n, k)) % n
    c = rng.integers(0, n - 2, k)
    # Map c into [0, n) \ {a, b} by skipping the two taken values in increasing order.
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c = c + (c >= lo)
    c = c + (c >= hi)
    return np.stack([a, b, c], axis=1)


# ---------------------------------------------------------------- identity


def identity(fi: Frame, fj: Frame, cfg) -> Estimate:
    """Reference row: T_ij = I."""
    return Estimate(np.eye(4))


# ---------------------------------------------------------------- SIFT (OpenCV)


def sift_ransac(fi: Frame, fj: Frame, cfg) -> Estimate:
    """SIFT on the preprocessed colour, Lowe ratio test, lift to 3D with depth, 3-point
    RANSAC (rigid, `cfg.ransac_threshold` m) and Kabsch on the inliers.

    Correspondences reported for the metrics are all ratio-test matches with valid depth
    at both ends, confidence 1 - d1/d2 (the ratio-test margin), not only RANSAC inliers.
    """
    import cv2

    sift = cv2.SIFT_create()
    kp_i, des_i = sift.detectAndCompute(cv2.cvtColor(fi.color, cv2.COLOR_RGB2GRAY), None)
    kp_j, des_j = sift.detectAndCompute(cv2.cvtColor(fj.color, cv2.COLOR_RGB2GRAY), None)
    if des_i is None or des_j is None or len(kp_i) < 3 or len(kp_j) < 2:
        raise PeerFailure("too few SIFT keypoints")
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(des_i, des_j, k=2)
    good = [m for m in knn if len(m) == 2 and m[0].distance < cfg.ratio * m[1].distance]
    if len(good) < 3:
        raise PeerFailure(f"{len(good)} ratio-test matches")
    uv_i = np.array([kp_i[m[0].queryIdx].pt for m in good], dtype=np.float64)
    uv_j = np.array([kp_j[m[0].trainIdx].pt for m in good], dtype=np.float64)
    conf = np.array([1.0 - m[0].distance / max(m[1].distance, 1e-12) for m in good])
    z_i = _depth_at(fi, uv_i)
    z_j = _depth_at(fj, uv_j)
    ok = (z_i > 0) & (z_j > 0)
    src = backproject(fi.K, uv_i[ok], z_i[ok])
    dst = backproject(fj.K, uv_j[ok], z_j[ok])
    pose, mask = ransac_rigid(src, dst, cfg.ransac_threshold, cfg.ransac_iterations, cfg.seed)
    return Estimate(pose, src, dst, conf[ok], float(mask.mean()),
                    {"matches": len(good), "with_depth": int(ok.sum()), "inliers": int(mask.sum())})


def _depth_at(frame: Frame, uv: np.ndarray) -> np.ndarray:
    """Depth of the pixel whose centre is nearest to each (u, v)."""
    h, w = frame.depth.shape
    u = np.clip(np.floor(uv[:, 0] + 0.5).astype(int), 0, w - 1)
    v = np.clip(np.floor(uv[:, 1] + 0.5).astype(int), 0, h - 1)
    return frame.depth[v, u].astype(np.float64)


# ---------------------------------------------------------------- FPFH (Open3D)


def _o3d_cloud(points, voxel):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if voxel > 0:
        pcd = pcd.voxel_down_sample(voxel)
    return pcd


def _normals(pcd, radius):
    import open3d as o3d

    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
    pcd.orient_normals_towards_camera_location(np.zeros(3))


def fpfh_ransac_icp(fi: Frame, fj: Frame, cfg) -> Estimate:
    """Depth clouds, voxel downsampling (`cfg.voxel` m), normals (radius 2 voxel), FPFH
    (radius 5 voxel), Open3D feature-matching RANSAC (distance 1.5 voxel, edge-length and
    distance checkers), then point-to-plane ICP on the full-resolution clouds (distance
    0.4 voxel, the Open3D pipeline's choice).

    Correspondences for the metrics: each downsampled source point's nearest target point
    in FPFH space (the matches the RANSAC samples, without mutual filter), confidence
    1 - d1/d2 of the two nearest feature distances.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    v = cfg.voxel
    full_i, full_j = depth_cloud(fi), depth_cloud(fj)
    if len(full_i) < 3 or len(full_j) < 3:
        raise PeerFailure("too few depth points")
    down_i, down_j = _o3d_cloud(full_i, v), _o3d_cloud(full_j, v)
    if len(down_i.points) < 3 or len(down_j.points) < 3:
        raise PeerFailure("too few points after downsampling")
    for p in (down_i, down_j):
        _normals(p, 2 * v)
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100)
    f_i = reg.compute_fpfh_feature(down_i, param)
    f_j = reg.compute_fpfh_feature(down_j, param)
    o3d.utility.random.seed(cfg.seed)
    result = reg.registration_ransac_based_on_feature_matching(
        down_i, down_j, f_i, f_j,
        mutual_filter=False,
        max_correspondence_distance=1.5 * v,
        estimation_method=reg.TransformationEstimationPointToPoint(False),
        ransac_n=3,
        checkers=[
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
        ],
        criteria=reg.RANSACConvergenceCriteria(cfg.fpfh_iterations, 0.999),
    )
    if len(result.correspondence_set) < 3:
        raise PeerFailure(f"RANSAC found {len(result.correspondence_set)} inliers")
    ci, cj = _o3d_cloud(full_i, 0), _o3d_cloud(full_j, 0)
    for p in (ci, cj):
        _normals(p, 2 * v)
    icp = reg.registration_icp(
        ci, cj, 0.4 * v, result.transformation, reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=30),
    )
    pose = np.asarray(icp.transformation).copy()
    # Feature-space matches (source -> nearest target), for the correspondence metrics.
    a = np.asarray(f_i.data).T
    b = np.asarray(f_j.data).T
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
    d = np.sqrt(np.maximum(d2, 0))
    nn = np.argsort(d, axis=1)[:, :2]
    rows = np.arange(len(a))
    d1 = d[rows, nn[:, 0]]
    dd = d[rows, nn[:, 1]] if d.shape[1] > 1 else d1
    conf = 1.0 - d1 / np.maximum(dd, 1e-12)
    src = np.asarray(down_i.points)
    dst = np.asarray(down_j.points)[nn[:, 0]]
    return Estimate(pose, src, dst, conf, float(icp.fitness), {
        "points": [len(down_i.points), len(down_j.points)],
        "ransac_inliers": len(result.correspondence_set),
        "icp_fitness": float(icp.fitness),
    })


# ---------------------------------------------------------------- RGB-D odometry (Open3D)


def rgbd_odometry(fi: Frame, fj: Frame, cfg) -> Estimate:
    """`compute_rgbd_odometry(source = i, target = j)` with the hybrid (photometric +
    geometric) Jacobian, identity initialisation, depth range (0, max_depth]; its
    transformation maps source-camera points into the target camera, i.e. T_ij."""
    import open3d as o3d

    def rgbd(f):
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(f.color)),
            o3d.geometry.Image(np.ascontiguousarray(f.depth, dtype=np.float32)),
            depth_scale=1.0, depth_trunc=cfg.max_depth, convert_rgb_to_intensity=True,
        )

    h, w = fi.depth.shape
    K = fi.K
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    option = o3d.pipelines.odometry.OdometryOption()
    option.depth_max = cfg.max_depth
    option.depth_min = 0.0
    option.depth_diff_max = cfg.odometry_depth_diff
    ok, trans, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
        rgbd(fi), rgbd(fj), intr, np.eye(4),
        o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(), option,
    )
    if not ok:
        raise PeerFailure("odometry did not converge")
    return Estimate(np.asarray(trans).copy(), confidence=1.0)


METHODS = {
    "identity": identity,
    "sift_ransac": sift_ransac,
    "fpfh_ransac_icp": fpfh_ransac_icp,
    "rgbd_odometry": rgbd_odometry,
}
