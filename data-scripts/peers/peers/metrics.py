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
        "error_2d_px": summarize(e2.tolist(), CORR_2D_THRESHOLDS_PX, int((~ok).sum())),
        "behind_camera": int((~ok).sum()),
    }


def summarize_method(records: list[dict]) -> dict:
    """Dataset summary of one method's per-pair records (schema in the README)."""
    rot = [r["rotation_deg"] for r in records]
    trans = [r["translation_cm"] for r in records]
    secs = [r["seconds"] for r in records]
    out = {
        "pairs": len(records),
        "failures": sum(1 for r in records if r["failed"]),
        "rotation_deg": summarize(rot, ROTATION_THRESHOLDS_DEG),
        "translation_cm": summarize(trans, TRANSLATION_THRESHOLDS_CM),
        "seconds_per_pair": {"mean": float(np.mean(secs)), "median": float(np.median(secs))},
        "correspondences": None,
    }
    if any(r.get("correspondences") is not None for r in records):
        # Mean over pairs of the per-pair inlier percentage; a pair without
        # correspondences contributes 0 % (it is a failure of the matcher).
        def mean_acc(key, thresholds):
            acc = []
            for t_idx, t in enumerate(thresholds):
                vals = [
                    r["correspondences"][key]["accuracy"][t_idx]["percent"]
                    if r.get("correspondences") else 0.0
                    for r in records
                ]
                acc.append({"threshold": t, "percent": float(np.mean(vals))})
            return acc

        evaluated = [r["correspondences"]["evaluated"] if r.get("correspondences") else 0
                     for r in records]
        out["correspondences"] = {
            "pairs_without": sum(1 for r in records if not r.get("correspondences")),
            "mean_evaluated": float(np.mean(evaluated)),
            "inlier_3d_cm": mean_acc("error_3d_cm", CORR_3D_THRESHOLDS_CM),
            "inlier_2d_px": mean_acc("error_2d_px", CORR_2D_THRESHOLDS_PX),
        }
    return out
