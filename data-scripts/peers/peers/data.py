"""Sequence loading, preprocessing and pair sampling, mirroring `anchorreg-rgbd`.

Owns: the 3DMatch/SUN3D and TUM loaders (frame list with camera-to-world poses), the
centre-square crop + resize with the project's pixel-centre convention (colour by an
area filter, depth by nearest neighbour, depth outside (0, max_depth] invalid), and the
UR&R / sliding / pair-list samplers. Pixel centres sit at integer coordinates.
"""

from __future__ import annotations

import bisect
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image


class DataError(Exception):
    """Bad or missing input; the message names the file or value."""


@dataclass
class FrameEntry:
    """One frame of a sequence before decoding; `pose` is camera-to-world (4x4)."""

    frame_id: int
    name: str
    color_path: Path
    depth_path: Path
    pose: np.ndarray
    depth_scale: float  # raw depth value per metre


@dataclass
class Sequence:
    """A sequence: frames in order and the full-resolution intrinsics (fx, fy, cx, cy)."""

    name: str
    frames: list[FrameEntry]
    intrinsics: tuple[float, float, float, float]


@dataclass
class Frame:
    """A preprocessed frame: colour uint8 (S, S, 3), depth float32 metres (0 invalid)."""

    color: np.ndarray
    depth: np.ndarray
    K: np.ndarray  # 3x3 intrinsics of the preprocessed image
    pose: np.ndarray  # camera-to-world
    name: str
    K_orig: np.ndarray  # 3x3 intrinsics of the original image (2D errors are measured there)
    cloud_orig: np.ndarray  # (N, 3) original depth at every 4th pixel (chamfer distance)
    preprocess_seconds: float = 0.0


def project_rotation(pose: np.ndarray, path: Path) -> np.ndarray:
    """Re-orthonormalise a printed pose's rotation by SVD, as the Rust loaders do."""
    if not np.all(np.isfinite(pose)):
        raise DataError(f"{path}: non-finite pose")
    r = pose[:3, :3]
    if np.linalg.norm(r.T @ r - np.eye(3)) >= 1e-3 or np.linalg.det(r) <= 0:
        raise DataError(f"{path}: pose rotation is not a rotation")
    u, _, vt = np.linalg.svd(r)
    out = pose.copy()
    out[:3, :3] = u @ vt
    out[3] = [0, 0, 0, 1]
    return out


def _read_matrix(path: Path, rows: int) -> np.ndarray:
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (OSError, ValueError) as e:
        raise DataError(f"{path}: {e}") from e
    if values.size != rows * rows:
        raise DataError(f"{path}: expected {rows * rows} numbers, found {values.size}")
    return values.reshape(rows, rows)


def open_threedmatch(directory: Path) -> Sequence:
    """3DMatch / SUN3D layout: frame-XXXXXX.{color,depth}.png, .pose.txt, intrinsics."""
    intr = None
    for cand in (directory / "camera-intrinsics.txt", directory.parent / "camera-intrinsics.txt"):
        if cand.exists():
            intr = _read_matrix(cand, 3)
            break
    if intr is None:
        raise DataError(f"{directory}: no camera-intrinsics.txt here or one level up")
    frames = []
    pattern = re.compile(r"frame-(\d+)\.color\.(png|jpg)$")
    for color in sorted(directory.iterdir()):
        m = pattern.match(color.name)
        if not m:
            continue
        stem = color.name[: -len(".color." + m.group(2))]
        depth = directory / f"{stem}.depth.png"
        pose_path = directory / f"{stem}.pose.txt"
        if not depth.exists() or not pose_path.exists():
            raise DataError(f"{color}: missing {depth.name} or {pose_path.name}")
        pose = _read_matrix(pose_path, 4)
        if not np.all(np.isfinite(pose)):
            continue  # lost tracking: dropped, as in every project loader
        frames.append(
            FrameEntry(int(m.group(1)), stem, color, depth, project_rotation(pose, pose_path), 1000.0)
        )
    if not frames:
        raise DataError(f"{directory}: no frames")
    return Sequence(directory.name, frames, (intr[0, 0], intr[1, 1], intr[0, 2], intr[1, 2]))


TUM_PRESETS = {
    "fr1": (517.3, 516.5, 318.6, 255.3),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
    "ros": (525.0, 525.0, 319.5, 239.5),
}


def _tum_list(path: Path) -> list[tuple[float, list[str]]]:
    rows = []
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(f"{path}: {e}") from e
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        tok = line.replace(",", " ").split()
        try:
            rows.append((float(tok[0]), tok[1:]))
        except (ValueError, IndexError) as e:
            raise DataError(f"{path}:{n}: {e}") from e
    return rows


def _associate(a: list[float], b: list[float], max_diff: float = 0.02) -> dict[int, int]:
    """TUM associate.py: greedy by increasing |t_a - t_b| < max_diff, each used once."""
    cand = sorted(
        (abs(ta - tb), i, j)
        for i, ta in enumerate(a)
        for j, tb in enumerate(b)
        if abs(ta - tb) < max_diff
    )
    used_a, used_b, out = set(), set(), {}
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out[i] = j
    return out


def _quat_pose(v) -> np.ndarray:
    """`tx ty tz qx qy qz qw` (numbers or their text) as a 4x4 pose."""
    tx, ty, tz, qx, qy, qz, qw = map(float, v[:7])
    q = np.array([qw, qx, qy, qz])
    w, x, y, z = q / np.linalg.norm(q)
    pose = np.eye(4)
    pose[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    pose[:3, 3] = [tx, ty, tz]
    return pose


def slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    """The unit quaternion a fraction `a` along the shorter arc from q0 to q1 (any
    component order, the same for both)."""
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 1.0 - 1e-12:
        return q0
    theta = np.arccos(min(d, 1.0))
    return (np.sin((1.0 - a) * theta) * q0 + np.sin(a * theta) * q1) / np.sin(theta)


def _pose_at(times: list[float], rows: np.ndarray, t: float, max_diff: float = 0.02):
    """The ground-truth pose (4x4) at time t, as the project's loader takes it: interpolated
    between the rows on either side of t (translation linearly, rotation by slerp) when
    both lie within max_diff, else the nearest row within max_diff, else None. `rows` are
    `tx ty tz qx qy qz qw` sorted by `times`."""
    k = bisect.bisect_right(times, t)
    if 0 < k < len(times) and t - times[k - 1] < max_diff and times[k] - t < max_diff:
        a = (t - times[k - 1]) / (times[k] - times[k - 1])
        v0, v1 = rows[k - 1], rows[k]
        return _quat_pose([*((1.0 - a) * v0[:3] + a * v1[:3]), *slerp(v0[3:], v1[3:], a)])
    near = [c for c in (k - 1, k) if 0 <= c < len(times) and abs(times[c] - t) < max_diff]
    if not near:
        return None
    return _quat_pose(rows[min(near, key=lambda c: abs(times[c] - t))])


def open_tum(directory: Path, intrinsics: tuple[float, float, float, float] | None) -> Sequence:
    """TUM layout: rgb.txt, depth.txt, groundtruth.txt; depth value / 5000 = metres.

    Intrinsics default to the fr1/fr2/fr3 preset named in the directory (else ROS 525);
    distortion is ignored, as in the project's loader.
    """
    rgb = _tum_list(directory / "rgb.txt")
    depth = _tum_list(directory / "depth.txt")
    gt = _tum_list(directory / "groundtruth.txt")
    if intrinsics is None:
        name = directory.name.lower().replace("freiburg", "fr")
        key = next((k for k in ("fr1", "fr2", "fr3") if k in name), "ros")
        intrinsics = TUM_PRESETS[key]
    rgb_depth = _associate([t for t, _ in rgb], [t for t, _ in depth])
    gt.sort(key=lambda r: r[0])
    gt_times = [t for t, _ in gt]
    gt_rows = np.array([list(map(float, v[:7])) for _, v in gt]).reshape(-1, 7)
    frames = []
    for i, (t, tok) in enumerate(rgb):
        if i not in rgb_depth:
            continue
        pose = _pose_at(gt_times, gt_rows, t)
        if pose is None or not np.all(np.isfinite(pose)):
            continue
        color = directory / tok[0]
        frames.append(
            FrameEntry(i, color.stem, color, directory / depth[rgb_depth[i]][1][0], pose, 5000.0)
        )
    if not frames:
        raise DataError(f"{directory}: no associated frames")
    return Sequence(directory.name, frames, intrinsics)


def open_sequence(directory: Path, tum_intrinsics=None) -> Sequence:
    """Detect the layout (TUM when rgb.txt exists, else 3DMatch) and open it."""
    if (directory / "rgb.txt").exists():
        return open_tum(directory, tum_intrinsics)
    return open_threedmatch(directory)


# ---------------------------------------------------------------- preprocessing


def _axis_map(start: int, length: int, out: int) -> tuple[float, float]:
    """Source coordinate of output pixel d is scale * d + offset (pixel centres)."""
    scale = length / out
    return scale, start + 0.5 * scale - 0.5


def _area_weights(src_len: int, dst_len: int, scale: float, offset: float) -> np.ndarray:
    """Dense (dst_len, src_len) box-filter matrix: overlap of each output pixel's
    footprint [c - s/2, c + s/2] with the source pixels [i - 1/2, i + 1/2]."""
    w = np.zeros((dst_len, src_len))
    i = np.arange(src_len)
    for d in range(dst_len):
        c = scale * d + offset
        lo = max(c - 0.5 * scale, -0.5)
        hi = min(c + 0.5 * scale, src_len - 0.5)
        if hi <= lo:
            w[d, int(round(min(max(c, 0), src_len - 1)))] = 1.0
            continue
        overlap = np.clip(np.minimum(hi, i + 0.5) - np.maximum(lo, i - 0.5), 0, None)
        w[d] = overlap / overlap.sum()
    return w


def _nearest_index(dst_len: int, src_len: int, scale: float, offset: float) -> np.ndarray:
    s = np.floor(scale * np.arange(dst_len) + offset + 0.5).astype(np.int64)
    return np.where((s >= 0) & (s < src_len), s, -1)


def preprocess(color: np.ndarray, depth: np.ndarray, intrinsics, size: int, max_depth: float):
    """Centre square crop (odd surplus right/bottom) and resize to `size`.

    Returns (colour uint8, depth float32 metres, K). Intrinsics follow c' = c - x0 for the
    crop and f' = s f, c' = s (c + 1/2) - 1/2 for the resize (s = size / side).
    """
    h, w = depth.shape
    if color.shape[:2] != (h, w):
        raise DataError(f"colour {color.shape[:2]} and depth {(h, w)} sizes differ")
    side = min(w, h)
    x0, y0 = (w - side) // 2, (h - side) // 2
    sx, ox = _axis_map(x0, side, size)
    sy, oy = _axis_map(y0, side, size)
    wx = _area_weights(w, size, sx, ox)
    wy = _area_weights(h, size, sy, oy)
    # Separable: rows then columns, as matrix products of the box-filter weights.
    horiz = wx.astype(np.float32) @ color.astype(np.float32)  # (h, size, 3)
    out_c = (wy.astype(np.float32) @ horiz.reshape(h, -1)).reshape(size, size, 3)
    out_c = np.clip(np.round(out_c), 0, 255).astype(np.uint8)
    ix = _nearest_index(size, w, sx, ox)
    iy = _nearest_index(size, h, sy, oy)
    out_d = depth[np.clip(iy, 0, None)][:, np.clip(ix, 0, None)].astype(np.float32)
    out_d[iy < 0] = 0
    out_d[:, ix < 0] = 0
    out_d[~np.isfinite(out_d) | (out_d <= 0) | (out_d > max_depth)] = 0
    fx, fy, cx, cy = intrinsics
    s = size / side
    K = np.array(
        [
            [fx * s, 0, s * (cx - x0 + 0.5) - 0.5],
            [0, fy * s, s * (cy - y0 + 0.5) - 0.5],
            [0, 0, 1],
        ]
    )
    return out_c, out_d, K


def load_frame(seq: Sequence, k: int, size: int, max_depth: float) -> Frame:
    """Decode frame `k` (position in `seq.frames`) and preprocess it."""
    e = seq.frames[k]
    try:
        color = np.asarray(Image.open(e.color_path).convert("RGB"))
        raw = np.asarray(Image.open(e.depth_path))
    except OSError as err:
        raise DataError(f"{e.color_path} / {e.depth_path}: {err}") from err
    if raw.dtype not in (np.uint16, np.int32, np.uint32, np.int64) or raw.ndim != 2:
        raise DataError(f"{e.depth_path}: depth must be single-channel 16-bit, got {raw.dtype}")
    raw = raw.astype(np.float64)
    depth = np.where((raw == 0) | (raw == 65535), 0.0, raw / e.depth_scale)
    start = time.perf_counter()
    c, d, K = preprocess(color, depth, seq.intrinsics, size, max_depth)
    seconds = time.perf_counter() - start
    fx, fy, cx, cy = seq.intrinsics
    K_orig = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    # As the project's evaluation: every 4th pixel of the original depth, any valid depth.
    sub = depth[::4, ::4]
    v, u = np.nonzero(sub > 0)
    z = sub[v, u]
    cloud = np.stack([(4 * u - cx) / fx * z, (4 * v - cy) / fy * z, z], axis=1)
    return Frame(c, d, K, e.pose, e.name, K_orig, cloud, seconds)


# ---------------------------------------------------------------- pairs


def urr_pairs(n: int, gap: int) -> list[tuple[int, int]]:
    """UR&R test pairs: frames[::gap], consecutive kept frames paired."""
    kept = list(range(0, n, gap))
    return list(zip(kept[:-1], kept[1:]))


def sliding_pairs(n: int, gap: int) -> list[tuple[int, int]]:
    """Every (i, i + gap)."""
    return [(i, i + gap) for i in range(max(n - gap, 0))]


def pair_list(path: Path, seq: Sequence) -> list[tuple[int, int]]:
    """Lines `[SCENE] ID_I ID_J` (dataset frame ids); a SCENE other than this sequence's
    name is skipped. Returns positions in `seq.frames`."""
    by_id = {f.frame_id: k for k, f in enumerate(seq.frames)}
    pairs = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        if len(tok) == 3 and tok[0] != seq.name:
            continue
        try:
            a, b = int(tok[-2]), int(tok[-1])
        except ValueError as e:
            raise DataError(f"{path}:{n}: {e}") from e
        if a not in by_id or b not in by_id:
            raise DataError(f"{path}:{n}: frame id {a} or {b} not in {seq.name}")
        pairs.append((by_id[a], by_id[b]))
    return pairs
