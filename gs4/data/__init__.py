"""RGB-D frames and the sequence readers.

``open_sequence(path_or_spec)`` recognises the layout on its own:

- ``synthetic`` or ``synthetic:KEY=VALUE,...``: the built-in procedural scenes
  (see :mod:`gs4.data.synthetic` for the keys);
- a TUM RGB-D folder (``rgb.txt``, ``depth.txt``, optional ``groundtruth.txt``);
- a ScanNet exported-frames folder (``color/``, ``depth/``, ``pose/``, ``intrinsic/``);
- a Replica folder in the NICE-SLAM layout (``results/frame*.jpg``, ``traj.txt``);
- an ICL-NUIM / Redwood / Open3D folder (``image/`` or ``color/``, ``depth/``, a ``.log``
  trajectory).
"""

from __future__ import annotations

from pathlib import Path

from gs4.data.base import Sequence
from gs4.data.classes import SCANNET20_CLASSES, SCANNET20_PALETTE, UNLABELLED, colorize_labels
from gs4.data.frame import Frame, SceneGeometry, resize_frame
from gs4.errors import DataError

__all__ = [
    "Frame",
    "Sequence",
    "SceneGeometry",
    "SCANNET20_CLASSES",
    "SCANNET20_PALETTE",
    "UNLABELLED",
    "colorize_labels",
    "resize_frame",
    "open_sequence",
    "detect_format",
]

SYNTHETIC_PREFIX = "synthetic"


def detect_format(path: Path) -> str:
    """Name of the layout of a dataset folder: 'tum', 'scannet', 'replica' or 'icl'."""
    if not path.exists():
        raise DataError(f"{path}: no such folder")
    if not path.is_dir():
        raise DataError(f"{path}: expected a dataset folder, got a file")
    if (path / "rgb.txt").is_file() and (path / "depth.txt").is_file():
        return "tum"
    if (path / "color").is_dir() and (path / "depth").is_dir() and (path / "pose").is_dir():
        return "scannet"
    if (path / "results").is_dir() and (path / "traj.txt").is_file():
        return "replica"
    if ((path / "image").is_dir() or (path / "color").is_dir()) and (path / "depth").is_dir():
        return "icl"
    raise DataError(
        f"{path}: unknown dataset layout; expected TUM (rgb.txt + depth.txt), ScanNet (color/ depth/ pose/ intrinsic/), "
        "Replica (results/ + traj.txt) or ICL/Open3D (image/ or color/, depth/, *.log)"
    )


def open_sequence(path_or_spec: str | Path, *, width: int | None = None, height: int | None = None) -> Sequence:
    """Open a dataset folder or a built-in scene spec as a :class:`Sequence`.

    ``width`` / ``height`` resize every frame (intrinsics scaled; depth and labels by
    nearest neighbour).
    """
    text = str(path_or_spec)
    if text == SYNTHETIC_PREFIX or text.startswith(SYNTHETIC_PREFIX + ":"):
        from gs4.data.synthetic import open_synthetic

        return open_synthetic(text[len(SYNTHETIC_PREFIX) + 1 :], width=width, height=height)
    path = Path(path_or_spec).expanduser()
    fmt = detect_format(path)
    if fmt == "tum":
        from gs4.data.tum import TUMSequence

        return TUMSequence(path, width=width, height=height)
    if fmt == "scannet":
        from gs4.data.scannet import ScanNetSequence

        return ScanNetSequence(path, width=width, height=height)
    if fmt == "replica":
        from gs4.data.replica import ReplicaSequence

        return ReplicaSequence(path, width=width, height=height)
    from gs4.data.icl import ICLSequence

    return ICLSequence(path, width=width, height=height)
