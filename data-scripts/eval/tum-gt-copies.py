#!/usr/bin/env python3
"""Copies of a TUM sequence whose ground truth is interpolated at each frame's colour
timestamp (`colour/`) or depth timestamp (`depth/`): rgb.txt, depth.txt and
groundtruth.txt are rewritten so that colour, depth and pose share that one timestamp per
frame (the frames paired as listed, row by row); the image folders are linked, not copied.
Used to tell what the motion capture's timing does to the fr1/rpy tables
(docs/results.md, "Ground truth at the colour time").

    data-scripts/eval/tum-gt-copies.py SEQUENCE_DIR OUT_DIR
writes OUT_DIR/colour/<name>/ and OUT_DIR/depth/<name>/. Needs numpy (the peers'
environment has it: ~/.cache/anchorreg/peers-venv/bin/python).
"""
import os
import sys
from pathlib import Path

import numpy as np

# One quaternion arc for this script and the peers' loader.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "peers"))
from peers.data import slerp  # noqa: E402


def rows(path: Path) -> list[list[str]]:
    return [l.split() for l in path.read_text().splitlines() if l.strip() and not l.startswith("#")]


def pose_at(gt: np.ndarray, t: float) -> np.ndarray:
    k = int(np.clip(np.searchsorted(gt[:, 0], t), 1, len(gt) - 1))
    t0, t1 = gt[k - 1, 0], gt[k, 0]
    a = float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0))
    p = (1 - a) * gt[k - 1, 1:4] + a * gt[k, 1:4]
    return np.concatenate([p, slerp(gt[k - 1, 4:8], gt[k, 4:8], a)])


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    src, out = Path(sys.argv[1]).resolve(), Path(sys.argv[2])
    rgb, depth = rows(src / "rgb.txt"), rows(src / "depth.txt")
    gt = np.array([[float(x) for x in r] for r in rows(src / "groundtruth.txt")])
    gt = gt[np.argsort(gt[:, 0])]
    if len(rgb) != len(depth):
        print(f"{src}: rgb.txt has {len(rgb)} rows, depth.txt {len(depth)}", file=sys.stderr)
        return 1
    for kind in ("colour", "depth"):
        seq = out / kind / src.name
        seq.mkdir(parents=True, exist_ok=True)
        for entry in ("rgb", "depth", "README.md"):
            link = seq / entry
            if (src / entry).exists() and not link.exists():
                os.symlink(src / entry, link)
        lines = {"rgb.txt": ["# color images"], "depth.txt": ["# depth maps"],
                 "groundtruth.txt": ["# ground truth trajectory (interpolated)"]}
        for (t_rgb, rgb_file), (t_depth, depth_file) in zip(rgb, depth):
            t = float(t_rgb if kind == "colour" else t_depth)
            lines["rgb.txt"].append(f"{t:.6f} {rgb_file}")
            lines["depth.txt"].append(f"{t:.6f} {depth_file}")
            lines["groundtruth.txt"].append(f"{t:.6f} " + " ".join(f"{x:.7f}" for x in pose_at(gt, t)))
        for name, text in lines.items():
            tmp = seq / (name + ".tmp")
            tmp.write_text("\n".join(text) + "\n")
            tmp.replace(seq / name)
    offsets = np.array([float(d[0]) - float(r[0]) for r, d in zip(rgb, depth)]) * 1e3
    print(f"{len(rgb)} frames; depth - colour stamps: mean |offset| {np.abs(offsets).mean():.1f} ms, "
          f"max {np.abs(offsets).max():.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
