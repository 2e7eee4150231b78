"""One RGB-D frame, its resizing, and a scene's ground-truth geometry."""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from gs4.errors import DataError


@dataclass(frozen=True)
class Frame:
    """An RGB-D frame in the OpenCV camera convention (pixel u's centre is at u).

    Fields::

        rgb             [H, W, 3] float32 in [0, 1]
        depth           [H, W]    float32 metres, 0 = missing
        K               [3, 3]    float64 intrinsics
        T_world_camera  [4, 4]    float64 camera-to-world, or None when unknown
        labels          [H, W]    int64 class ids, UNLABELLED (255) where none, or None
        index           position of the frame in its sequence
        timestamp       seconds
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray | None = None
    labels: np.ndarray | None = None
    index: int = 0
    timestamp: float = 0.0

    def __post_init__(self) -> None:
        rgb, depth, K = self.rgb, self.depth, self.K
        if not (isinstance(rgb, np.ndarray) and rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.float32):
            raise DataError(f"Frame {self.index}: rgb must be a float32 [H, W, 3] array, got {_describe(rgb)}")
        h, w = rgb.shape[:2]
        if not (isinstance(depth, np.ndarray) and depth.shape == (h, w) and depth.dtype == np.float32):
            raise DataError(f"Frame {self.index}: depth must be a float32 [{h}, {w}] array (metres), got {_describe(depth)}")
        if not (isinstance(K, np.ndarray) and K.shape == (3, 3) and np.isfinite(K).all()):
            raise DataError(f"Frame {self.index}: K must be a finite [3, 3] array, got {_describe(K)}")
        if self.T_world_camera is not None:
            T = self.T_world_camera
            if not (isinstance(T, np.ndarray) and T.shape == (4, 4) and np.isfinite(T).all()):
                raise DataError(f"Frame {self.index}: T_world_camera must be a finite [4, 4] array, got {_describe(T)}")
        if self.labels is not None:
            lab = self.labels
            if not (isinstance(lab, np.ndarray) and lab.shape == (h, w) and lab.dtype == np.int64):
                raise DataError(f"Frame {self.index}: labels must be an int64 [{h}, {w}] array, got {_describe(lab)}")

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])


def _describe(x: object) -> str:
    if isinstance(x, np.ndarray):
        return f"{x.dtype} array of shape {list(x.shape)}"
    return type(x).__name__


def rgb_to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Float RGB [H, W, 3] in [0, 1] -> 8-bit RGB [H, W, 3] uint8 (clipped, rounded)."""
    return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int], dst_size: tuple[int, int]) -> np.ndarray:
    """Intrinsics for an image resized from src_size (W, H) to dst_size (W, H).

    Uses the OpenCV pixel-centre convention: a pixel centre u maps to
    (u + 0.5) * s - 0.5, so cx' = (cx + 0.5) * sx - 0.5.
    K: [..., 3, 3], a NumPy array (returns float64) or a torch tensor (returns a new tensor
    of its dtype and device).
    """
    assert tuple(K.shape[-2:]) == (3, 3), K.shape
    sx = dst_size[0] / src_size[0]
    sy = dst_size[1] / src_size[1]
    out = K.clone() if hasattr(K, "clone") else np.array(K, dtype=np.float64, copy=True)
    out[..., 0, 0] *= sx
    out[..., 1, 1] *= sy
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out


def resize_depth(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize a depth map without interpolating across edges (nearest neighbour). [H, W] -> [height, width]."""
    return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)


def resize_frame(frame: Frame, width: int, height: int) -> Frame:
    """The frame resized to width x height with K scaled to match.

    Colour uses area averaging when shrinking (linear when enlarging); depth and labels use
    nearest neighbour so no value is invented across a depth or class edge.
    """
    if width <= 0 or height <= 0:
        raise DataError(f"resize: width and height must be positive, got {width}x{height}")
    if (width, height) == (frame.width, frame.height):
        return frame
    rgb, depth, K = resize_images(frame.rgb, frame.depth, frame.K, width, height)
    labels = None
    if frame.labels is not None:
        labels = cv2.resize(frame.labels.astype(np.int32), (width, height), interpolation=cv2.INTER_NEAREST).astype(np.int64)
    return replace(frame, rgb=rgb, depth=depth, labels=labels, K=K)


def resize_images(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour [H, W, 3] float in [0, 1], depth [H, W] float32 and K [3, 3] resized to width x
    height as :func:`resize_frame` resizes a frame: colour area-averaged when shrinking
    (linear when enlarging) and returned float32 in [0, 1], depth nearest, K scaled."""
    h, w = depth.shape
    shrink = width < w and height < h
    small = cv2.resize(np.ascontiguousarray(rgb, dtype=np.float32), (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    K = scale_intrinsics(np.asarray(K, dtype=np.float64), (w, h), (width, height))
    return np.clip(small, 0.0, 1.0).astype(np.float32), resize_depth(np.asarray(depth, dtype=np.float32), width, height), K


@dataclass(frozen=True)
class SceneGeometry:
    """Ground-truth geometry of a scene: a triangle mesh with a class id per face.

    vertices [P, 3] float64 world metres, triangles [T, 3] int64, face_labels [T] int64.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    face_labels: np.ndarray

    def __post_init__(self) -> None:
        v, t, f = self.vertices, self.triangles, self.face_labels
        if v.ndim != 2 or v.shape[1] != 3:
            raise DataError(f"SceneGeometry: vertices must be [P, 3], got {list(v.shape)}")
        if t.ndim != 2 or t.shape[1] != 3:
            raise DataError(f"SceneGeometry: triangles must be [T, 3], got {list(t.shape)}")
        if f.shape != (t.shape[0],):
            raise DataError(f"SceneGeometry: face_labels must be [{t.shape[0]}], got {list(f.shape)}")

    @staticmethod
    def load_npz(path) -> "SceneGeometry":
        try:
            with np.load(path) as z:
                return SceneGeometry(
                    vertices=np.asarray(z["vertices"], dtype=np.float64),
                    triangles=np.asarray(z["triangles"], dtype=np.int64),
                    face_labels=np.asarray(z["face_labels"], dtype=np.int64),
                )
        except (OSError, KeyError, ValueError) as exc:
            raise DataError(f"{path}: cannot read scene geometry (expected an .npz with vertices, triangles, face_labels): {exc}") from exc
