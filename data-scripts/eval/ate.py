"""Absolute trajectory error (ATE) of TUM trajectories, as the TUM benchmark's evaluate_ate:
estimated positions associated with the ground truth by timestamp (within 0.02 s), aligned by
the rigid motion (Horn's method, no scale) that minimises their distance, then the RMSE, mean
and median of the remaining position errors.

    python3 data-scripts/eval/ate.py ESTIMATE.txt GROUNDTRUTH.txt
    python3 data-scripts/eval/ate.py --peer-odometry PAIRS.json --method rgbd_odometry \
        GROUNDTRUTH.txt

The second form chains a peer's consecutive pairwise poses (`records.<method>[]`, pairs
(k, k + 1), `t_ij` mapping camera k into camera k + 1; a TUM frame's name is its timestamp)
into a camera-to-world trajectory starting at the identity, and scores it the same way.
Needs only numpy.
"""
import argparse
import json
import sys

import numpy as np


def read_tum(path):
    rows = []
    for line in open(path):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        v = [float(x) for x in line.split()[:8]]
        rows.append(v)
    return np.array(rows)


def associate(est_t, gt_t, max_difference=0.02):
    pairs = []
    for i, t in enumerate(est_t):
        k = int(np.argmin(np.abs(gt_t - t)))
        if abs(gt_t[k] - t) < max_difference:
            pairs.append((i, k))
    return pairs


def align(model, data):
    """Rotation R and translation t minimising |R model + t - data| (3 x N arrays)."""
    mu_m, mu_d = model.mean(1, keepdims=True), data.mean(1, keepdims=True)
    w = (data - mu_d) @ (model - mu_m).T
    u, _, vt = np.linalg.svd(w)
    s = np.eye(3)
    if np.linalg.det(u @ vt) < 0:
        s[2, 2] = -1
    r = u @ s @ vt
    return r, mu_d - r @ mu_m


def ate(est, gt):
    pairs = associate(est[:, 0], gt[:, 0])
    if len(pairs) < 3:
        sys.exit(f"only {len(pairs)} estimated poses have a ground-truth pose within 0.02 s")
    model = np.array([est[i, 1:4] for i, _ in pairs]).T
    data = np.array([gt[k, 1:4] for _, k in pairs]).T
    r, t = align(model, data)
    errors = np.linalg.norm(r @ model + t - data, axis=0)
    return {"poses": len(pairs), "rmse_m": float(np.sqrt(np.mean(errors ** 2))),
            "mean_m": float(errors.mean()), "median_m": float(np.median(errors)),
            "max_m": float(errors.max())}


def chain_peer(pairs_path, method):
    """The peer's consecutive pairs chained; a TUM frame's name is its timestamp."""
    records = sorted(json.load(open(pairs_path))["records"][method], key=lambda r: r["i"])
    pose = np.eye(4)
    rows = [[float(records[0]["name_i"]), 0.0, 0.0, 0.0]]
    for r in records:
        if r["j"] != r["i"] + 1:
            sys.exit(f"{pairs_path}: pair ({r['i']}, {r['j']}) is not consecutive")
        pose = pose @ np.linalg.inv(np.array(r["t_ij"]))  # T_wc_j = T_wc_i inv(T_ij)
        rows.append([float(r["name_j"]), *pose[:3, 3]])
    return np.array(rows)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("estimate", nargs="?")
    p.add_argument("groundtruth")
    p.add_argument("--peer-odometry")
    p.add_argument("--method", default="rgbd_odometry")
    a = p.parse_args()
    gt = read_tum(a.groundtruth)
    est = chain_peer(a.peer_odometry, a.method) if a.peer_odometry else read_tum(a.estimate)
    print(json.dumps(ate(est, gt), indent=1))


if __name__ == "__main__":
    main()
