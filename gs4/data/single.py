"""Single RGB-D frames from TUM, NYU Depth v2 (raw) and SUN RGB-D, for zero-shot checks.

- TUM: uint16 PNG, depth_m = value / 5000.
- NYU raw: 16-bit PGM of Kinect disparity-like values stored byte-swapped; as Open3D's
  ``create_from_nyu_format``: raw = byteswap(value), depth_m = 351.3 / (1092.5 - raw)
  where 0 < raw < 1092, else missing. Intrinsics: NYU v2's calibration.
- SUN: uint16 PNG whose bits are rotated by 3: depth_mm = (v >> 3) | (v << 13) & 0xffff.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from gs4.camera import make_K
from gs4.data.frame import Frame
from gs4.data.imageio import KINECT_DEFAULT_INTRINSICS, _imread, check_depth, read_rgb
from gs4.errors import DataError

NYU_INTRINSICS = (518.8579, 519.4696, 325.5824, 253.7362)


def nyu_raw_to_metres(raw_pgm: np.ndarray) -> np.ndarray:
    """[H, W] uint16 values as decoded from the PGM -> float32 metres."""
    raw = raw_pgm.byteswap().astype(np.float64)
    valid = (raw > 0) & (raw < 1092)
    return np.where(valid, 351.3 / (1092.5 - np.where(valid, raw, 0.0)), 0.0).astype(np.float32)


def sun_png_to_metres(v: np.ndarray) -> np.ndarray:
    """[H, W] uint16 SUN RGB-D depth with rotated bits -> float32 metres."""
    v = v.astype(np.uint32)
    return ((((v >> 3) | (v << 13)) & 0xFFFF).astype(np.float32) / 1000.0)


def load_single_frame(color: Path, depth: Path, kind: Literal["tum", "nyu", "sun"]) -> Frame:
    """One frame from a colour + depth file pair of the given dataset kind."""
    color, depth = Path(color), Path(depth)
    rgb = read_rgb(color)
    raw = _imread(depth, -1)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(f"{depth}: expected a single-channel 16-bit depth image, got {raw.dtype} {list(raw.shape)}")
    if kind == "tum":
        d = raw.astype(np.float32) / 5000.0
        K = make_K(*KINECT_DEFAULT_INTRINSICS)
    elif kind == "nyu":
        d = nyu_raw_to_metres(raw)
        K = make_K(*NYU_INTRINSICS)
    elif kind == "sun":
        d = sun_png_to_metres(raw)
        K = make_K(*KINECT_DEFAULT_INTRINSICS)
    else:
        raise DataError(f"unknown single-frame kind {kind!r}; expected 'tum', 'nyu' or 'sun'")
    if d.shape != rgb.shape[:2]:
        raise DataError(f"{depth}: depth size {d.shape[::-1]} differs from colour {rgb.shape[1::-1]}")
    return Frame(rgb=rgb, depth=check_depth(d, depth), K=K, index=0)


def shared_single_frames(data_root: Path) -> dict[str, Frame]:
    """The TUM / NYU / SUN frames of ``shared/data/single_frames``."""
    root = Path(data_root) / "single_frames"
    return {
        "tum": load_single_frame(root / "TUM_color.png", root / "TUM_depth.png", "tum"),
        "nyu": load_single_frame(root / "NYU_color.ppm", root / "NYU_depth.pgm", "nyu"),
        "sun": load_single_frame(root / "SUN_color.jpg", root / "SUN_depth.png", "sun"),
    }
