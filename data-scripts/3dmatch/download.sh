#!/usr/bin/env bash
# Download and unpack the 3DMatch RGB-D scenes (the owners' "RGB-D reconstruction
# datasets") into the layout anchorreg's 3DMatch loader reads:
#   <out>/<scene>/camera-intrinsics.txt
#   <out>/<scene>/seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}
#
# Usage: download.sh OUT_DIR [test|train|all]     (default: test)
# Needs: curl (or wget), unzip. About 6 GB for the 8 test scenes, far more for train.
set -euo pipefail

out=${1:?usage: download.sh OUT_DIR [test|train|all]}
which_set=${2:-test}
here=$(cd "$(dirname "$0")" && pwd)
base="http://vision.princeton.edu/projects/2016/3DMatch/downloads/rgbd-datasets"

case "$which_set" in
  test) lists=("$here/scenes_test.txt") ;;
  train) lists=("$here/scenes_train.txt") ;;
  all) lists=("$here/scenes_test.txt" "$here/scenes_train.txt") ;;
  *) echo "unknown set '$which_set' (test, train or all)" >&2; exit 2 ;;
esac

fetch() {  # url dest
  if command -v curl > /dev/null; then curl -fL --retry 3 -o "$2" "$1"; else wget -O "$2" "$1"; fi
}

mkdir -p "$out"
for list in "${lists[@]}"; do
  while read -r scene; do
    [ -z "$scene" ] && continue
    if [ -f "$out/$scene/camera-intrinsics.txt" ]; then
      echo "$scene: present"
      continue
    fi
    echo "$scene: downloading"
    fetch "$base/$scene.zip" "$out/$scene.zip.partial"
    mv "$out/$scene.zip.partial" "$out/$scene.zip"
    unzip -q -o "$out/$scene.zip" -d "$out"
    rm "$out/$scene.zip"
    # Some archives keep colour as .color.png, some as .color.jpg: both are read.
    [ -f "$out/$scene/camera-intrinsics.txt" ] || { echo "$scene: no camera-intrinsics.txt after unzip" >&2; exit 1; }
  done < "$list"
done
echo "done: $out"
