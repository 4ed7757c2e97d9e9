#!/usr/bin/env python3
"""Export ScanNet .sens files to the layout that anchorreg's ScanNet loader reads.

For each scene, writes:

    <out>/<scene>/color/N.jpg                    colour as stored in the .sens (JPEG, 1296x968)
    <out>/<scene>/depth/N.png                    uint16 millimetres (640x480), 0 = invalid
    <out>/<scene>/pose/N.txt                     4x4 camera-to-world (-inf where tracking failed)
    <out>/<scene>/intrinsic/intrinsic_color.txt  4x4
    <out>/<scene>/intrinsic/intrinsic_depth.txt  4x4
    <out>/<scene>/intrinsic/extrinsic_color.txt  4x4
    <out>/<scene>/intrinsic/extrinsic_depth.txt  4x4

This is the layout of ScanNet's own SensReader export. The colour JPEG bytes are copied
as they are (no re-encoding); depth is decompressed and written as 16-bit PNG.

Requires: numpy, Pillow.

    python export_sens.py --sens-root scans_test --out scannet_test --scenes splits/scannetv2_test.txt
"""

import argparse
import os
import struct
import sys
import zlib

import numpy as np
from PIL import Image

COLOR_JPEG = 2
DEPTH_RAW = 0
DEPTH_ZLIB = 1


def read_exact(f, n):
    data = f.read(n)
    if len(data) != n:
        raise ValueError(f"{f.name}: truncated (wanted {n} bytes, got {len(data)})")
    return data


def read_matrix(f):
    return np.array(struct.unpack("<16f", read_exact(f, 64)), dtype=np.float64).reshape(4, 4)


def write_text_atomic(path, text):
    tmp = path + ".partial"
    with open(tmp, "w") as out:
        out.write(text)
    os.replace(tmp, path)


def matrix_text(m):
    return "\n".join(" ".join(f"{v:.9g}" for v in row) for row in m) + "\n"


def export_scene(sens_path, out_dir, frame_skip):
    with open(sens_path, "rb") as f:
        (version,) = struct.unpack("<I", read_exact(f, 4))
        if version != 4:
            raise ValueError(f"{sens_path}: unsupported .sens version {version}")
        (name_len,) = struct.unpack("<Q", read_exact(f, 8))
        read_exact(f, name_len)  # sensor name
        intrinsic_color = read_matrix(f)
        extrinsic_color = read_matrix(f)
        intrinsic_depth = read_matrix(f)
        extrinsic_depth = read_matrix(f)
        color_type, depth_type = struct.unpack("<ii", read_exact(f, 8))
        color_w, color_h, depth_w, depth_h = struct.unpack("<IIII", read_exact(f, 16))
        (depth_shift,) = struct.unpack("<f", read_exact(f, 4))
        (num_frames,) = struct.unpack("<Q", read_exact(f, 8))
        if color_type != COLOR_JPEG:
            raise ValueError(f"{sens_path}: colour compression {color_type}, expected JPEG")
        if depth_type not in (DEPTH_RAW, DEPTH_ZLIB):
            raise ValueError(f"{sens_path}: unsupported depth compression {depth_type}")

        for sub in ("color", "depth", "pose", "intrinsic"):
            os.makedirs(os.path.join(out_dir, sub), exist_ok=True)
        for name, m in (
            ("intrinsic_color", intrinsic_color),
            ("extrinsic_color", extrinsic_color),
            ("intrinsic_depth", intrinsic_depth),
            ("extrinsic_depth", extrinsic_depth),
        ):
            write_text_atomic(os.path.join(out_dir, "intrinsic", name + ".txt"), matrix_text(m))

        for i in range(num_frames):
            pose = read_matrix(f)
            read_exact(f, 16)  # colour and depth timestamps
            color_size, depth_size = struct.unpack("<QQ", read_exact(f, 16))
            color = read_exact(f, color_size)
            depth = read_exact(f, depth_size)
            if i % frame_skip != 0:
                continue
            if depth_type == DEPTH_ZLIB:
                depth = zlib.decompress(depth)
            depth = np.frombuffer(depth, dtype="<u2")
            if depth.size != depth_w * depth_h:
                raise ValueError(f"{sens_path}: frame {i} depth has {depth.size} values")
            if depth_shift != 1000.0:
                # The loader reads millimetres; rescale other depth units.
                depth = np.clip(depth * (1000.0 / depth_shift), 0, 65535)
            depth_img = Image.frombytes("I;16", (depth_w, depth_h), depth.astype("<u2").tobytes())
            tmp = os.path.join(out_dir, "depth", f"{i}.png.partial")
            depth_img.save(tmp, format="PNG")
            os.replace(tmp, os.path.join(out_dir, "depth", f"{i}.png"))
            tmp = os.path.join(out_dir, "color", f"{i}.jpg.partial")
            with open(tmp, "wb") as out:
                out.write(color)
            os.replace(tmp, os.path.join(out_dir, "color", f"{i}.jpg"))
            write_text_atomic(os.path.join(out_dir, "pose", f"{i}.txt"), matrix_text(pose))
    return num_frames, (color_w, color_h), (depth_w, depth_h)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sens-root", required=True,
                        help="directory holding <scene>/<scene>.sens (as downloaded)")
    parser.add_argument("--out", required=True, help="output root")
    parser.add_argument("--scenes", help="file with one scene name per line (default: all)")
    parser.add_argument("--frame-skip", type=int, default=1,
                        help="export every k-th frame (ids keep the original numbering)")
    args = parser.parse_args()
    if args.frame_skip < 1:
        sys.exit("--frame-skip must be >= 1")

    if args.scenes:
        with open(args.scenes) as f:
            scenes = [line.strip() for line in f if line.strip() and not line.startswith("#")]
    else:
        scenes = sorted(d for d in os.listdir(args.sens_root)
                        if os.path.isfile(os.path.join(args.sens_root, d, d + ".sens")))
    for scene in scenes:
        sens = os.path.join(args.sens_root, scene, scene + ".sens")
        if not os.path.isfile(sens):
            sys.exit(f"missing {sens}")
        n, color_size, depth_size = export_scene(sens, os.path.join(args.out, scene), args.frame_skip)
        print(f"{scene}: {n} frames, colour {color_size}, depth {depth_size}")


if __name__ == "__main__":
    main()
