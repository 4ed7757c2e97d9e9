"""Command line: run the classical peers on the pairs of one sequence.

    python -m peers SEQUENCE_DIR --out DIR [--size 128] [--gap 20] [--sliding | --pairs FILE]
                    [--methods identity,sift_ransac,fpfh_ransac_icp,rgbd_odometry]

Writes DIR/pairs.json (one record per method and pair), DIR/summary.json (schema in the
README) atomically, and prints the Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import data, metrics
from .tables import tables
from .methods import METHODS, PeerFailure


def write_json(path: Path, obj) -> None:
    """Write atomically: a temp file in the same directory, then rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".partial")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)


def parse_args(argv):
    p = argparse.ArgumentParser(prog="peers", description=__doc__.splitlines()[0])
    p.add_argument("sequence", type=Path, help="3DMatch/SUN3D or TUM sequence directory")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--size", type=int, default=128, choices=[128, 256])
    p.add_argument("--gap", type=int, default=20)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--sliding", action="store_true", help="all pairs (i, i + gap)")
    g.add_argument("--pairs", type=Path, help="pair list: lines [SCENE] ID_I ID_J")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--max-depth", type=float, default=6.0, help="metres; deeper is invalid")
    p.add_argument("--tum-intrinsics", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"))
    p.add_argument("--ratio", type=float, default=0.8, help="Lowe ratio (SIFT)")
    p.add_argument("--ransac-threshold", type=float, default=0.05, help="metres (SIFT)")
    p.add_argument("--ransac-iterations", type=int, default=2000, help="SIFT RANSAC")
    p.add_argument("--voxel", type=float, default=0.05, help="FPFH voxel size, metres")
    p.add_argument("--fpfh-iterations", type=int, default=100000, help="FPFH RANSAC")
    p.add_argument("--odometry-depth-diff", type=float, default=0.07,
                   help="RGB-D odometry depth gate, metres")
    p.add_argument("--top-k", type=int, default=metrics.TOP_K)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.gap < 1:
        p.error("--gap must be at least 1")
    for m in args.methods.split(","):
        if m not in METHODS:
            p.error(f"unknown method {m!r}; choose from {', '.join(METHODS)}")
    return args


def run(args) -> dict:
    seq = data.open_sequence(args.sequence, args.tum_intrinsics)
    n = len(seq.frames)
    if args.pairs:
        pairs, protocol = data.pair_list(args.pairs, seq), f"list:{args.pairs.name}"
    elif args.sliding:
        pairs, protocol = data.sliding_pairs(n, args.gap), "sliding"
    else:
        pairs, protocol = data.urr_pairs(n, args.gap), "urr"
    if not pairs:
        raise data.DataError(f"{args.sequence}: no pairs for {n} frames at gap {args.gap}")
    methods = args.methods.split(",")
    # Load the libraries before timing, so the first pair does not pay for the import.
    if "sift_ransac" in methods:
        import cv2  # noqa: F401
    if {"fpfh_ransac_icp", "rgbd_odometry"} & set(methods):
        import open3d  # noqa: F401
    cache: dict[int, data.Frame] = {}

    def frame(k):
        if k not in cache:
            cache[k] = data.load_frame(seq, k, args.size, args.max_depth)
        return cache[k]

    records = {m: [] for m in methods}
    for i, j in pairs:
        fi, fj = frame(i), frame(j)
        t_gt = metrics.relative_pose(fi.pose, fj.pose)
        for m in methods:
            start = time.perf_counter()
            failed, reason, est = False, None, None
            try:
                est = METHODS[m](fi, fj, args)
                pose = est.pose
                if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
                    raise PeerFailure("non-finite pose")
            except PeerFailure as e:
                failed, reason, pose = True, str(e), np.eye(4)
            seconds = time.perf_counter() - start
            rot, trans = metrics.pose_errors(pose, t_gt)
            corr = None
            if est is not None and est.src is not None and len(est.src) > 0:
                # 2D errors in the target's original camera, as the project's evaluation.
                corr = metrics.correspondence_errors(
                    est.src, est.dst, est.conf, t_gt, fj.K_orig, args.top_k)
            records[m].append({
                "i": i, "j": j,
                "error": {"rotation_deg": rot, "translation_cm": trans},
                "chamfer_m": metrics.aligned_chamfer_m(fi.cloud_orig, fj.cloud_orig, pose),
                "correspondences": corr,
                "confidence": est.confidence if est is not None else 0.0,
                "seconds": seconds,
                "failed": failed, "reason": reason,
                "frame_i": seq.frames[i].frame_id, "frame_j": seq.frames[j].frame_id,
                "name_i": fi.name, "name_j": fj.name,
                "t_ij": pose.tolist(), "t_ij_gt": t_gt.tolist(),
                "info": est.info if est is not None else {},
            })
    header = {
        "schema": "anchorreg-peers/1",
        "sequence": str(args.sequence), "name": seq.name, "frames": n,
        "size": args.size, "gap": args.gap, "protocol": protocol, "pairs": len(pairs),
        "max_depth_m": args.max_depth, "top_k": args.top_k,
        "preprocess_seconds_per_frame": float(np.mean([f.preprocess_seconds for f in cache.values()])),
        "pose_convention": "T_ij = inv(T_wc_j) T_wc_i maps camera-i points into camera j",
        "settings": {k: getattr(args, k) for k in (
            "ratio", "ransac_threshold", "ransac_iterations", "voxel", "fpfh_iterations", "odometry_depth_diff", "seed")},
    }
    summary = dict(header, methods=[metrics.summarize_method(m, r) for m, r in records.items()])
    write_json(args.out / "pairs.json", dict(header, records=records))
    write_json(args.out / "summary.json", summary)
    return summary


def markdown(summary: dict) -> str:
    """The pose and correspondence tables of one run (see `peers.tables`)."""
    s = summary
    head = (f"{s['name']}, {s['protocol']} pairs at gap {s['gap']}, "
            f"{s['size']}x{s['size']}, {s['pairs']} pairs\n\n")
    return head + tables([s])


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        summary = run(args)
    except data.DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
