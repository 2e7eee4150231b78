"""The splat side of the viewer, as pure numpy: which chunk a Gaussian belongs to, the
colour of a Gaussian in each colour mode, viser 1.1.1's packed splat buffer, and the
display styles that make a sparse map readable (scaled Gaussians, or points at the means).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gs4.camera import rotmat_to_quat

#: Colour of Gaussians whose class id is outside the palette (unlabelled). [3] uint8
UNLABELLED_COLOUR = np.array([128, 128, 128], dtype=np.uint8)

# Stops of matplotlib's viridis colour map, for opacity / age colouring. [5, 3]
_VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float32
) / 255.0


class ChunkIndex:
    """Which chunk a creating-frame id belongs to, and the frame ids of a chunk."""

    def __init__(self, chunk_frames: int) -> None:
        if chunk_frames <= 0:
            raise ValueError(f"chunk_frames must be positive, got {chunk_frames}")
        self.chunk_frames = int(chunk_frames)

    def chunk_of(self, frame_ids: np.ndarray) -> np.ndarray:
        """Chunk id of each frame id. [M] int64 -> [M] int64"""
        frame_ids = np.asarray(frame_ids, dtype=np.int64)
        return np.floor_divide(frame_ids, self.chunk_frames)

    def chunks_of(self, frame_ids: np.ndarray) -> np.ndarray:
        """Sorted unique chunk ids touched by some frame ids. [M] -> [K] int64"""
        return np.unique(self.chunk_of(frame_ids))

    def frame_ids_of(self, chunks: np.ndarray) -> np.ndarray:
        """Every frame id that belongs to the chunks. [K] -> [K * chunk_frames] int64"""
        chunks = np.asarray(chunks, dtype=np.int64).reshape(-1)
        return (chunks[:, None] * self.chunk_frames + np.arange(self.chunk_frames)[None, :]).reshape(-1)

    def split(self, frame_id: np.ndarray) -> dict[int, np.ndarray]:
        """Row indices of each chunk present in ``frame_id`` [N] -> {chunk: [n_c] int64}."""
        c = self.chunk_of(frame_id)
        if c.size == 0:
            return {}
        order = np.argsort(c, kind="stable")
        sorted_c = c[order]
        starts = np.flatnonzero(np.r_[True, sorted_c[1:] != sorted_c[:-1]])
        ends = np.r_[starts[1:], sorted_c.size]
        return {int(sorted_c[s]): order[s:e] for s, e in zip(starts, ends)}


def colormap(values: np.ndarray) -> np.ndarray:
    """Viridis colours of values in [0, 1] (clipped). [N] -> [N, 3] float32"""
    v = np.clip(np.asarray(values, dtype=np.float32), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    lo = np.minimum(np.floor(v).astype(np.int64), len(_VIRIDIS) - 2)
    t = (v - lo)[:, None]
    return (_VIRIDIS[lo] * (1 - t) + _VIRIDIS[lo + 1] * t).astype(np.float32)


def palette_colours(labels: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Palette colours of class ids, grey where unlabelled. [N] int, [C, 3] uint8 -> [N, 3] float32"""
    labels = np.asarray(labels, dtype=np.int64)
    out = np.broadcast_to(UNLABELLED_COLOUR, labels.shape + (3,)).copy()
    valid = (labels >= 0) & (labels < len(palette))
    out[valid] = palette[labels[valid]]
    return out.astype(np.float32) / 255.0


def pack_rgba(rgb: np.ndarray, opacities: np.ndarray) -> np.ndarray:
    """The splat buffer's colour word: bytes (r, g, b, a). [N, 3], [N] in [0, 1] -> [N] uint32"""
    n = rgb.shape[0]
    assert rgb.shape == (n, 3) and opacities.shape == (n,), (rgb.shape, opacities.shape)
    rgba = np.empty((n, 4), dtype=np.uint8)
    rgba[:, :3] = np.clip(rgb * 255.0, 0, 255).astype(np.uint8)
    rgba[:, 3] = np.clip(opacities * 255.0, 0, 255).astype(np.uint8)
    return rgba.view(np.uint32)[:, 0]


def pack_splats(centers: np.ndarray, covariances: np.ndarray, rgba: np.ndarray) -> np.ndarray:
    """viser's Gaussian splat buffer: 8 uint32 words per splat (32 bytes).

    centers [N, 3] float, covariances [N, 3, 3] float, rgba [N] uint32 (see
    :func:`pack_rgba`). Returns [N, 8] uint32 in viser 1.1.1's layout: xyz float32, a
    reserved word, the upper-triangular covariance as 6 float16, then RGBA.
    """
    n = centers.shape[0]
    assert centers.shape == (n, 3) and covariances.shape == (n, 3, 3) and rgba.shape == (n,)
    buf = np.zeros((n, 8), dtype=np.uint32)
    buf[:, 0:3] = np.ascontiguousarray(centers, dtype=np.float32).view(np.uint32)
    triu = covariances.reshape(n, 9)[:, [0, 1, 2, 4, 5, 8]].astype(np.float16)
    buf[:, 4:7] = np.ascontiguousarray(triu).view(np.uint32)
    buf[:, 7] = rgba
    return buf


def floor_covariances(covariances: np.ndarray, min_std: float) -> np.ndarray:
    """Covariances with ``min_std**2`` added on the diagonal, float32 (float16 on the wire
    cannot hold thinner splats). [N, 3, 3] -> [N, 3, 3]"""
    out = np.array(covariances, dtype=np.float32, copy=True)
    idx = np.arange(3)
    out[:, idx, idx] += np.float32(min_std * min_std)
    return out


def T_to_wxyz_position(T_world_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """viser's (wxyz, position) of a camera-to-world pose. [4, 4] -> ([4], [3])"""
    T = np.asarray(T_world_camera, dtype=np.float64)
    assert T.shape == (4, 4), T.shape
    wxyz = rotmat_to_quat(torch.from_numpy(T[:3, :3].copy())).reshape(4).numpy()
    return wxyz, T[:3, 3].copy()




#: A chunk's splat node keeps room to grow: it is sent padded with invisible splats up to
#: its capacity, because every change of the browser's total splat count makes viser
#: 1.1.1's browser side draw nothing but one splat until its depth sort of the new count
#: arrives (the sort order it keeps is replaced by zeros, and a sort of an older count is
#: dropped). A browser whose sorts lag behind a count that changes every few frames (a
#: software-rendering one on a busy laptop) then shows no map at all. So the count changes
#: only when nodes are made, for RESERVE_CHUNKS chunks at once (see ``app.scene``), each
#: with room for ``RESERVE_HEADROOM`` times the largest recent chunk, or when a chunk
#: outgrows its room.
RESERVE_CHUNKS = 8
RESERVE_HEADROOM = 1.5
CHUNK_SLACK = 256


def room_for(n: int) -> int:
    """The capacity of a node made for up to ``n`` splats: ``RESERVE_HEADROOM`` times as
    many (at least CHUNK_SLACK more), in steps of 256."""
    return int(np.ceil(max(RESERVE_HEADROOM * n, n + CHUNK_SLACK) / 256.0) * 256)


def padded(centers: np.ndarray, covariances: np.ndarray, words: np.ndarray, capacity: int, min_std: float):
    """The arrays with ``capacity - N`` invisible splats (:func:`padding_splat`, at the first
    centre) appended. [N, 3], [N, 3, 3], [N] uint32 -> [capacity, 3], [capacity, 3, 3], [capacity]"""
    n = centers.shape[0]
    k = capacity - n
    assert n > 0 and k >= 0, (n, capacity)
    if k == 0:
        return centers, covariances, words
    _, cov, word = padding_splat(min_std)
    return (
        np.concatenate([centers, np.repeat(centers[:1], k, axis=0)]),
        np.concatenate([covariances, np.broadcast_to(cov, (k, 3, 3))]),
        np.concatenate([words, np.repeat(word, k)]),
    )


def padding_splat(min_std: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One invisible splat (opacity 0, ``min_std`` wide) at the origin: centre [1, 3],
    covariance [1, 3, 3], colour word [1] uint32."""
    return np.zeros((1, 3), np.float32), (np.eye(3, dtype=np.float32) * np.float32(min_std**2))[None], np.zeros(1, np.uint32)


def padding_buffer(capacity: int, min_std: float) -> np.ndarray:
    """A node's buffer holding only padding: :func:`padding_splat` packed once and repeated.
    [capacity, 8] uint32"""
    return np.repeat(pack_splats(*padding_splat(min_std)), capacity, axis=0)


#: How splats are drawn: as the map's Gaussians (optionally scaled), or as small opaque
#: dots at their means (what a sparse stage-3/4 map is easiest to read as).
SPLAT_SHAPES: tuple[str, ...] = ("Gaussians", "Points")
#: Standard deviation of a dot in the "Points" shape at scale 1 (metres).
POINT_STD_M = 0.006
#: Range of the splat size factor.
SPLAT_SCALE_RANGE = (0.1, 3.0)


def styled_covariances(covariances: np.ndarray, shape: str, scale: float, min_std: float) -> np.ndarray:
    """The covariances a splat node shows. ``Gaussians``: the map's, times ``scale**2``;
    ``Points``: isotropic dots of standard deviation ``POINT_STD_M * scale``. Both floored
    at ``min_std`` (see :func:`floor_covariances`). [N, 3, 3] -> [N, 3, 3] float32"""
    if shape not in SPLAT_SHAPES:
        raise ValueError(f"splat shape {shape!r}: expected one of {', '.join(SPLAT_SHAPES)}")
    n = covariances.shape[0]
    assert covariances.shape == (n, 3, 3), covariances.shape
    if shape == "Points":
        std = POINT_STD_M * float(scale)
        return np.broadcast_to(np.eye(3, dtype=np.float32) * np.float32(max(std, min_std) ** 2), (n, 3, 3)).copy()
    return floor_covariances(np.asarray(covariances, dtype=np.float32) * np.float32(scale * scale), min_std)


def styled_colours(words: np.ndarray, shape: str) -> np.ndarray:
    """Colour words (see :func:`pack_rgba`) of a shape: dots are opaque. [N] uint32 -> [N] uint32"""
    if shape == "Points":
        return words | np.uint32(0xFF000000)  # byte 3 (alpha) of the little-endian word
    return words


#: Means kept per chunk to estimate where the map lies.
BOUNDS_SAMPLE = 256


@dataclass(frozen=True)
class Bounds:
    """Where a set of Gaussians lies, robust to strays: the 5th and 95th percentile of
    their means per world axis, and how many there are. Built from a subsample of each
    chunk's means weighted by the chunk's size (:func:`bounds_sample`, :meth:`of`)."""

    lo: np.ndarray  # [3]
    hi: np.ndarray  # [3]
    count: int

    @staticmethod
    def of(samples: "list[tuple[np.ndarray, int]]") -> "Bounds | None":
        """Bounds of several chunks, each given as (its sampled means [m, 3], its size); None when empty."""
        parts = [(np.asarray(m, np.float64), int(n)) for m, n in samples if len(m) and n > 0]
        if not parts:
            return None
        pts = np.concatenate([m for m, _ in parts])
        w = np.concatenate([np.full(len(m), n / len(m)) for m, n in parts])
        lo, hi = np.empty(3), np.empty(3)
        for axis in range(3):
            order = np.argsort(pts[:, axis])
            cdf = np.cumsum(w[order]) / w.sum()
            v = pts[order, axis]
            lo[axis], hi[axis] = v[np.searchsorted(cdf, 0.05)], v[min(np.searchsorted(cdf, 0.95), len(v) - 1)]
        return Bounds(lo=lo, hi=hi, count=int(sum(n for _, n in parts)))

    @property
    def centre(self) -> np.ndarray:
        """The middle of the box. [3]"""
        return 0.5 * (self.lo + self.hi)

    @property
    def radius(self) -> float:
        """Half the box's diagonal (at least 5 cm)."""
        return max(0.5 * float(np.linalg.norm(self.hi - self.lo)), 0.05)


def bounds_sample(centers: np.ndarray, k: int = BOUNDS_SAMPLE) -> np.ndarray:
    """An evenly strided subsample of at most ``k`` means. [N, 3] -> [min(N, k), 3] float32"""
    n = centers.shape[0]
    assert centers.shape == (n, 3), centers.shape
    if n <= k:
        return np.array(centers, dtype=np.float32)
    return np.array(centers[np.linspace(0, n - 1, k).astype(np.int64)], dtype=np.float32)
