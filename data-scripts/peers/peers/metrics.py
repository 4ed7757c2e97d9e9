"""Pose and correspondence metrics of the project's evaluation (UR&R / SyncMatch protocol).

Owns: rotation / translation errors, the ErrorSummary of `anchorreg_geometry::metrics`
(count, mean, median, accuracy at thresholds, `<=` counts as within), and the per-pair
correspondence inlier percentages over the K = 500 most confident correspondences.
All relative poses map camera-i points into camera j: T_ij = inv(T_wc_j) T_wc_i.
"""

from __future__ import annotations

import numpy as np

ROTATION_THRESHOLDS_DEG = [5.0, 10.0, 45.0]
TRANSLATION_THRESHOLDS_CM = [5.0, 10.0, 25.0]
CORR_3D_THRESHOLDS_CM = [1.0, 5.0, 10.0]
CORR_2D_THRESHOLDS_PX = [1.0, 2.0, 5.0]
TOP_K = 500


def relative_pose(pose_i: np.ndarray, pose_j: np.ndarray) -> np.ndarray:
    """T_ij = inv(T_wc_j) T_wc_i (maps camera-i points into camera j)."""
    return np.linalg.inv(pose_j) @ pose_i


def rotation_error_deg(r: np.ndarray, r_gt: np.ndarray) -> float:
    """acos(clamp((tr(R R_gt^T) - 1) / 2, -1, 1)) in degrees."""
    c = (np.trace(r @ r_gt.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def pose_errors(t_est: np.ndarray, t_gt: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error |t - t_gt| in cm)."""
    return (
        rotation_error_deg(t_est[:3, :3], t_gt[:3, :3]),
        float(np.linalg.norm(t_est[:3, 3] - t_gt[:3, 3]) * 100.0),
    )


def summarize(errors: list[float], thresholds: list[float], failures: int = 0) -> dict:
    """ErrorSummary: {count, mean, median, accuracy: [{threshold, percent}]}; `failures`
    extra entries count as outside every threshold (in the denominator only)."""
    e = np.sort(np.asarray(errors, dtype=np.float64))
    n = e.size
    if n == 0:
        return {"count": 0, "mean": None, "median": None,
                "accuracy": [{"threshold": t, "percent": 0.0} for t in thresholds]}
    median = e[n // 2] if n % 2 else 0.5 * (e[n // 2 - 1] + e[n // 2])
    total = n + failures
    return {
        "count": int(n),
        "mean": float(e.mean()),
        "median": float(median),
        "accuracy": [
            {"threshold": t, "percent": 100.0 * float(np.sum(e <= t)) / total} for t in thresholds
        ],
    }


def project(K: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Pinhole projection of (N, 3) points; NaN rows for z <= 0."""
    z = x[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * x[:, 0] / z + K[0, 2]
        v = K[1, 1] * x[:, 1] / z + K[1, 2]
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv


def correspondence_errors(src: np.ndarray, dst: np.ndarray, conf: np.ndarray,
                          t_gt: np.ndarray, K_j: np.ndarray, top_k: int = TOP_K) -> dict:
    """Errors of the `top_k` most confident correspondences (x_i in camera i, x_j in
    camera j, metres) under the ground truth T_ij.

    3D: |T_ij x_i - x_j| in cm. 2D: |pi_j(T_ij x_i) - pi_j(x_j)| in px with the target
    intrinsics; a point on or behind the target image plane is a 2D outlier at every
    threshold and is left out of the 2D mean / median. Stable order on equal confidences.
    """
    order = np.argsort(-conf, kind="stable")[:top_k]
    xs, xd = src[order], dst[order]
    moved = xs @ t_gt[:3, :3].T + t_gt[:3, 3]
    e3 = np.linalg.norm(moved - xd, axis=1) * 100.0
    a, b = project(K_j, moved), project(K_j, xd)
    ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
    e2 = np.linalg.norm(a[ok] - b[ok], axis=1)
    return {
        "evaluated": int(order.size),
        "error_3d_cm": summarize(e3.tolist(), CORR_3D_THRESHOLDS_CM),
        "error_2d_px": summarize(e2.tolist(), CORR_2D_THRESHOLDS_PX, int((~ok).sum()))
        if e2.size else None,
        "behind_camera": int((~ok).sum()),
    }


def aligned_chamfer_m(src: np.ndarray, dst: np.ndarray, t_est: np.ndarray) -> float | None:
    """Symmetric chamfer distance (metres) between the source cloud moved by the estimate
    and the target cloud: (mean_p min_q |p - q| + mean_q min_p |p - q|) / 2."""
    import open3d as o3d

    if len(src) == 0 or len(dst) == 0:
        return None
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src @ t_est[:3, :3].T + t_est[:3, 3]))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst))
    return 0.5 * float(np.mean(a.compute_point_cloud_distance(b))
                       + np.mean(b.compute_point_cloud_distance(a)))


def _pooled_inliers(records: list[dict], key: str) -> list[float] | None:
    """Inlier percentages over all evaluated correspondences of all pairs (each pair
    weighted by its evaluated count, as `anchorreg_trainer::eval`); pairs without
    correspondences (or without any 2D error) are left out."""
    sums, count = np.zeros(3), 0.0
    for r in records:
        c = r.get("correspondences")
        if not c or not c.get(key):
            continue
        sums += c["evaluated"] * np.array([a["percent"] for a in c[key]["accuracy"]])
        count += c["evaluated"]
    return (sums / count).tolist() if count > 0 else None


def summarize_method(name: str, records: list[dict]) -> dict:
    """One method's dataset summary: the fields of `anchorreg_trainer::eval::EvalSummary`
    (method, pairs, pose, chamfer_m, inliers_3d_percent, inliers_2d_percent,
    seconds_per_pair) plus failures, the median time and the correspondence pair count."""
    rot = [r["error"]["rotation_deg"] for r in records]
    trans = [r["error"]["translation_cm"] for r in records]
    secs = [r["seconds"] for r in records]
    chamfers = [r["chamfer_m"] for r in records if r["chamfer_m"] is not None]
    return {
        "method": name,
        "pairs": len(records),
        "pose": {
            "rotation_deg": summarize(rot, ROTATION_THRESHOLDS_DEG),
            "translation_cm": summarize(trans, TRANSLATION_THRESHOLDS_CM),
        },
        "chamfer_m": float(np.mean(chamfers)) if chamfers else None,
        "inliers_3d_percent": _pooled_inliers(records, "error_3d_cm"),
        "inliers_2d_percent": _pooled_inliers(records, "error_2d_px"),
        "seconds_per_pair": float(np.mean(secs)),
        "failures": sum(1 for r in records if r["failed"]),
        "seconds_per_pair_median": float(np.median(secs)),
        "pairs_with_correspondences": sum(1 for r in records if r.get("correspondences")),
        "mean_evaluated": float(np.mean([
            r["correspondences"]["evaluated"] if r.get("correspondences") else 0
            for r in records])),
    }
