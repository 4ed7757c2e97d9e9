#!/usr/bin/env python3
"""Write ScanNet v2 split lists for anchorreg.

The v2 test split is the 100 scenes scene0707_00 .. scene0806_00 (one scan each), the
content of `scannetv2_test.txt` in the ScanNet repository (Tasks/Benchmark). The train
and validation lists (`scannetv2_train.txt`, `scannetv2_val.txt`) are not derivable and
are copied from that repository's files if given.

    python make_splits.py --out splits [--official-dir path/to/Tasks/Benchmark]

With --official-dir, the generated test list is checked against the official file.
"""

import argparse
import os
import shutil
import sys


def test_scenes():
    return [f"scene{i:04d}_00" for i in range(707, 807)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--official-dir", help="directory holding scannetv2_{train,val,test}.txt")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    scenes = test_scenes()
    if args.official_dir:
        with open(os.path.join(args.official_dir, "scannetv2_test.txt")) as f:
            official = [line.strip() for line in f if line.strip()]
        if official != scenes:
            sys.exit("official scannetv2_test.txt differs from scene0707_00..scene0806_00; use it")
        for name in ("scannetv2_train.txt", "scannetv2_val.txt"):
            src = os.path.join(args.official_dir, name)
            if os.path.isfile(src):
                shutil.copy(src, os.path.join(args.out, name))
    tmp = os.path.join(args.out, "scannetv2_test.txt.partial")
    with open(tmp, "w") as f:
        f.write("\n".join(scenes) + "\n")
    os.replace(tmp, os.path.join(args.out, "scannetv2_test.txt"))
    print(f"wrote {len(scenes)} test scenes to {args.out}/scannetv2_test.txt")


if __name__ == "__main__":
    main()
