"""Merge several `summary.json` files into two Markdown tables (pose and correspondences),
one row per run and method:

    python -m peers.tables out/peers/*/summary.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _pct(acc):
    return " | ".join(f"{a['percent']:.1f}" for a in acc)


def _f(x):
    return "-" if x is None else f"{x:.2f}"


def tables(summaries: list[dict]) -> str:
    """Pose table then correspondence table for the given summaries, in order."""
    pose = [
        "| data | pairs | size | method | fail | R@5° | R@10° | R@45° | R mean° | R med° "
        "| t@5cm | t@10cm | t@25cm | t mean cm | t med cm | s/pair |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    corr = [
        "| data | pairs | size | method | 3D@1cm | 3D@5cm | 3D@10cm | 2D@1px | 2D@2px "
        "| 2D@5px | evaluated/pair |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        data = f"{s['name']}"
        pairs = f"{s['protocol']} gap {s['gap']} ({s['pairs']})"
        for m, r in s["methods"].items():
            rd, tc = r["rotation_deg"], r["translation_cm"]
            pose.append(
                f"| {data} | {pairs} | {s['size']} | {m} | {r['failures']} | {_pct(rd['accuracy'])} "
                f"| {_f(rd['mean'])} | {_f(rd['median'])} | {_pct(tc['accuracy'])} "
                f"| {_f(tc['mean'])} | {_f(tc['median'])} | {r['seconds_per_pair']['mean']:.3f} |"
            )
            c = r["correspondences"]
            if c:
                corr.append(
                    f"| {data} | {pairs} | {s['size']} | {m} | {_pct(c['inlier_3d_cm'])} "
                    f"| {_pct(c['inlier_2d_px'])} | {c['mean_evaluated']:.0f} |"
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
