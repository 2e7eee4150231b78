"""The layout of Microsoft 7-Scenes, 3DMatch and tsdf-fusion: one file per frame and stream.

A sequence folder holds ``frame-XXXXXX.color.png`` (or ``.jpg``), ``frame-XXXXXX.depth.png``
(uint16 millimetres; 0 and 7-Scenes' 65535 are missing) and ``frame-XXXXXX.pose.txt``
(a 4x4 camera-to-world matrix). Frames are ordered by their number.

- A frame without a pose file, or whose pose has non-finite entries (7-Scenes marks frames
  KinectFusion lost with ``inf``), has an unknown pose (``T_world_camera = None``).
- A frame with a colour file but no depth file, or the other way round, is an error
  naming the frame.
- Intrinsics come from ``camera-intrinsics.txt`` (a 3x3 matrix) in the folder or its
  parent (3DMatch and tsdf-fusion keep it next to the frame folders), else the 7-Scenes
  defaults (fx = fy = 585, cx = 320, cy = 240 for 640x480).
- Colour and depth come from two cameras; where their sizes differ but their aspect
  ratios agree (within :data:`ASPECT_TOLERANCE`), colour is resized to the depth resolution (the intrinsics are the depth
  image's) with a warning; other size pairs are rejected.
- The two cameras are not registered to each other (the intrinsics are the depth
  camera's): colour is warped onto the depth image by the scale and shift that
  :func:`gs4.data.colour_alignment.estimate_colour_alignment` finds on
  :data:`ALIGNMENT_FRAMES` frames spread over the sequence, when it finds one
  (``gs4 info`` shows it).

The dataset itself ships scene folders holding ``seq-01``, ``seq-02``, ...: open one
sequence by its folder (``.../redkitchen/seq-01``); opening the scene folder is an error
that lists its sequences.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import cv2
import numpy as np

from gs4.data.base import Sequence
from gs4.data.calibration import defaults, read_intrinsics_txt
from gs4.data.colour_alignment import ColourAlignment, estimate_colour_alignment
from gs4.data.frame import Frame
from gs4.data.imageio import check_depth, read_depth_png, read_pose_txt, read_rgb
from gs4.errors import DataError

SEVEN_SCENES_DEPTH_SCALE = 1000.0
SEVEN_SCENES_INVALID_DEPTH = 65535
SEVEN_SCENES_INTRINSICS = (585.0, 585.0, 320.0, 240.0)
SEVEN_SCENES_SIZE = (640, 480)
INTRINSICS_NAME = "camera-intrinsics.txt"
COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Largest relative difference of the colour and depth aspect ratios that resizing accepts
#: (0.5 % moves no pixel of a 640-wide image by more than about 1.6 pixels).
ASPECT_TOLERANCE = 0.005
#: Frames the colour-onto-depth warp is estimated on.
ALIGNMENT_FRAMES = 8
_FRAME_FILE = re.compile(r"^(frame-(\d+))\.(color|depth|pose)(\.[A-Za-z]+)$")
_SEQ_FOLDER = re.compile(r"^seq-\d+$")


def is_sevenscenes_folder(path: Path) -> bool:
    """Whether a folder holds frames in this layout (a ``frame-*.color.*`` file)."""
    return any(p.suffix.lower() in COLOR_SUFFIXES for p in path.glob("frame-*.color.*"))


def sevenscenes_sequences(path: Path) -> list[Path]:
    """The ``seq-NN`` sub-folders of a 7-Scenes scene folder that hold frames, sorted."""
    return sorted(p for p in path.iterdir() if p.is_dir() and _SEQ_FOLDER.match(p.name) and is_sevenscenes_folder(p))


def _frame_files(path: Path) -> list[tuple[str, Path, Path, Path]]:
    """(frame stem, colour, depth, pose) per frame, by frame number; the pose path may not exist."""
    color: dict[int, tuple[str, Path]] = {}
    depth: dict[int, tuple[str, Path]] = {}
    for p in path.iterdir():
        m = _FRAME_FILE.match(p.name)
        if m is None:
            continue
        stem, number, stream, suffix = m.group(1), int(m.group(2)), m.group(3), m.group(4).lower()
        if stream == "color" and suffix in COLOR_SUFFIXES:
            if number in color:
                raise DataError(f"{path}: {stem} has two colour files ({color[number][1].name}, {p.name}); keep one")
            color[number] = (stem, p)
        elif stream == "depth" and suffix == ".png":
            depth[number] = (stem, p)
    for number in sorted(set(color) | set(depth)):
        if number not in depth:
            stem, c = color[number]
            raise DataError(f"{path}: frame {stem} has a colour file ({c.name}) but no depth file (expected {stem}.depth.png)")
        if number not in color:
            stem, _ = depth[number]
            raise DataError(f"{path}: frame {stem} has a depth file but no colour file (expected {stem}.color.png or .jpg)")
    return [(color[n][0], color[n][1], depth[n][1], path / f"{color[n][0]}.pose.txt") for n in sorted(color)]


class SevenScenesSequence(Sequence):
    format_name = "7scenes"

    def __init__(self, path: Path, *, width: int | None = None, height: int | None = None) -> None:
        self.path = Path(path)
        files = _frame_files(self.path)
        if not files:
            raise DataError(f"{self.path}: no frame-XXXXXX.color.png / .jpg files")
        self._stems = [stem for stem, _, _, _ in files]
        self._color = [c for _, c, _, _ in files]
        self._depth = [d for _, _, d, _ in files]
        self._numbers = [int(stem.split("-")[1]) for stem in self._stems]
        self._poses = [read_pose_txt(pf) if pf.is_file() else None for _, _, _, pf in files]
        d0 = read_depth_png(self._depth[0], SEVEN_SCENES_DEPTH_SCALE)
        native = (d0.shape[1], d0.shape[0])
        found = [f / INTRINSICS_NAME for f in (self.path, self.path.parent) if (f / INTRINSICS_NAME).is_file()]
        if found:
            calibration = read_intrinsics_txt(found[0])
        else:
            calibration = defaults(*SEVEN_SCENES_INTRINSICS, SEVEN_SCENES_SIZE, native, f"7-Scenes defaults (no {INTRINSICS_NAME})")
        self._warned_resize = False
        self._alignment: ColourAlignment | None = None
        name = f"{self.path.parent.name}/{self.path.name}" if _SEQ_FOLDER.match(self.path.name) else self.path.name
        super().__init__(
            name=name,
            num_frames=len(files),
            native_size=native,
            native_K=calibration.K,
            distortion=calibration.distortion,
            intrinsics_source=calibration.source,
            width=width,
            height=height,
            has_poses=all(T is not None for T in self._poses),
            has_labels=False,
        )

    @property
    def colour_alignment(self) -> ColourAlignment:
        """The warp of colour onto depth (estimated on first use)."""
        if self._alignment is None:
            picks = np.unique(np.linspace(0, len(self) - 1, ALIGNMENT_FRAMES).round().astype(int))
            self._alignment = estimate_colour_alignment([self._read(int(i)) for i in picks])
        return self._alignment

    def describe(self) -> dict:
        info = super().describe()
        info["colour_alignment"] = self.colour_alignment.describe()
        return info

    def _load(self, i: int) -> Frame:
        rgb, depth = self._read(i)
        return Frame(
            rgb=self.colour_alignment.warp(rgb), depth=depth, K=self._native_K.copy(), T_world_camera=self._poses[i], labels=None, index=i,
            timestamp=self._numbers[i] / 30.0,
        )

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame i's colour [H, W, 3] at the depth size and depth [H, W] metres, as stored."""
        w, h = self.native_size
        depth_path = self._depth[i]
        depth = read_depth_png(depth_path, SEVEN_SCENES_DEPTH_SCALE, invalid=SEVEN_SCENES_INVALID_DEPTH)
        if depth.shape != (h, w):
            raise DataError(f"{depth_path}: depth is {depth.shape[1]}x{depth.shape[0]}, but the sequence's first depth image is {w}x{h}")
        check_depth(depth, depth_path)
        rgb = read_rgb(self._color[i])
        if rgb.shape[:2] != (h, w):
            rgb = self._colour_to_depth_size(rgb, i)
        return rgb, depth

    def _colour_to_depth_size(self, rgb: np.ndarray, i: int) -> np.ndarray:
        """Colour [H', W', 3] resized to the depth size when the aspect ratios agree, else an error."""
        w, h = self.native_size
        ch, cw = rgb.shape[:2]
        if abs(cw * h - ch * w) > ASPECT_TOLERANCE * ch * w:
            raise DataError(
                f"{self._color[i]}: colour is {cw}x{ch} but depth {self._depth[i].name} is {w}x{h}; "
                "their aspect ratios differ, so colour cannot be resized onto the depth image"
            )
        if not self._warned_resize:
            self._warned_resize = True
            warnings.warn(f"{self.path}: colour images are {cw}x{ch} and depth {w}x{h}; colour is resized to the depth size")
        shrink = cw > w
        return np.clip(cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR), 0.0, 1.0).astype(np.float32)
