"""Small numpy helpers on rigid transforms [4, 4] (float64, metres) shared by the trackers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gs4.camera import is_rigid
from gs4.errors import TrackingError

__all__ = ["pose_change", "view_distance", "orthonormalise", "checked_pose"]


def pose_change(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (metres) and rotation (degrees) between two poses [4, 4]."""
    d = np.linalg.inv(T_a) @ T_b
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(np.arccos(cos)))


def view_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Distance between two camera centres (metres) and angle between their optical axes
    (degrees) of T_world_camera poses [4, 4]: how far apart two views are, whatever the roll."""
    cos = float(np.clip(T_a[:3, 2] @ T_b[:3, 2], -1.0, 1.0))
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), math.degrees(math.acos(cos))


def orthonormalise(T: np.ndarray) -> np.ndarray:
    """Project the rotation block back onto SO(3) (removes float drift). [4, 4] -> [4, 4]."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


def checked_pose(index: int, T: Any) -> np.ndarray:
    """A refined T_world_camera of frame ``index`` as float64 [4, 4]; TrackingError unless it is a finite rigid transform."""
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not is_rigid(arr):
        raise TrackingError(
            f"frame {index}: refined T_world_camera must be a finite rigid [4, 4] transform, got "
            f"{'shape ' + str(list(arr.shape)) if arr.shape != (4, 4) else np.array2string(arr, precision=4)}"
        )
    return arr
