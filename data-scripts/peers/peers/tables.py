"""Merge several `summary.json` files into two Markdown tables (pose and correspondences),
one row per run and method:

    python -m peers.tables out/peers/*/summary.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _f(x):
    return "-" if x is None else f"{x:.2f}"


def _three(v):
    return " / ".join(f"{x:.1f}" for x in v) if v else "-"


def tables(summaries: list[dict]) -> str:
    """Pose table then correspondence table for the given summaries, in order; the
    columns of the project's evaluation tables plus the failure count."""
    pose = [
        "| data | pairs | size | method | fail | R acc 5/10/45 deg | R mean | R med "
        "| t acc 5/10/25 cm | t mean | t med | chamfer (m) | s/pair |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    corr = [
        "| data | pairs | size | method | 3D inliers 1/5/10 cm (%) | 2D inliers 1/2/5 px (%) "
        "| evaluated/pair |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        pairs = f"{s['protocol']} gap {s['gap']} ({s['pairs']})"
        for r in s["methods"]:
            rd, tc = r["pose"]["rotation_deg"], r["pose"]["translation_cm"]
            chamfer = "-" if r["chamfer_m"] is None else f"{r['chamfer_m']:.4f}"
            pose.append(
                f"| {s['name']} | {pairs} | {s['size']} | {r['method']} | {r['failures']} "
                f"| {_three([a['percent'] for a in rd['accuracy']])} | {_f(rd['mean'])} "
                f"| {_f(rd['median'])} | {_three([a['percent'] for a in tc['accuracy']])} "
                f"| {_f(tc['mean'])} | {_f(tc['median'])} | {chamfer} "
                f"| {r['seconds_per_pair']:.3f} |"
            )
            if r["inliers_3d_percent"] is not None:
                corr.append(
                    f"| {s['name']} | {pairs} | {s['size']} | {r['method']} "
                    f"| {_three(r['inliers_3d_percent'])} | {_three(r['inliers_2d_percent'])} "
                    f"| {r['mean_evaluated']:.0f} |"
                )
    return "\n".join(pose + [""] + corr)


def main(argv=None) -> int:
    paths = [Path(p) for p in (sys.argv[1:] if argv is None else argv)]
    if not paths:
        print("usage: python -m peers.tables SUMMARY.json...", file=sys.stderr)
        return 2
    print(tables([json.loads(p.read_text()) for p in paths]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
