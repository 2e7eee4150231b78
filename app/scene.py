"""The 3D scene the browser shows: splat chunks, keyframe frustums, trajectories, and a
ground grid at the floor's height.

Gaussians are grouped by the frame that created them: chunk ``c`` holds the Gaussians of
frames ``[c * k, (c + 1) * k)`` (``k = AppConfig.chunk_frames``) and is one viser splat
node, ``/splats/c``. A frame re-sends only the chunks whose frame ids it touched, never the
whole map. Each chunk caches its packed colours per colour mode (one ``uint32`` RGBA per
splat), so switching the mode re-sends colours from the cache without asking the worker
for the map. Trajectories are chunked the same way (``/trajectory/<kind>/c``) and a chunk
is re-sent only when one of its poses moved. A chunk's node keeps room to grow (it is
padded with invisible splats), and nodes are made ahead for the chunks to come
(``app.splats.RESERVE_CHUNKS`` at once) and kept when a chunk empties, so that the
browser's total splat count rarely changes (why: see ``app.splats.RESERVE_CHUNKS``). The
splat style (scaled Gaussians, or dots at the means: :func:`app.splats.styled_covariances`)
applies to every chunk sent.

Everything here consumes numpy snapshots (see ``gs4.slam.system.MapSnapshot``: ``means
[N,3]``, ``covariances [N,3,3]``, ``rgb [N,3]``, ``opacities [N]``, ``labels [N]``,
``frame_id [N]``); nothing touches map tensors. :class:`SceneSync` methods are safe to call
from several threads (one lock).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from app.config import COLOUR_MODES, AppConfig
from app.splats import (
    RESERVE_CHUNKS,
    SPLAT_SHAPES,
    Bounds,
    ChunkIndex,
    bounds_sample,
    padded,
    padding_buffer,
    padding_splat,
    room_for,
    T_to_wxyz_position,
    colormap,
    pack_rgba,
    pack_splats,
    palette_colours,
    styled_colours,
    styled_covariances,
)
from gs4.camera import rotmat_to_quat

KEYFRAME_COLOUR = (40, 90, 200)
CURRENT_COLOUR = (230, 30, 30)
TRAJECTORY_COLOURS = {"estimated": (230, 120, 20), "reference": (30, 160, 60)}
#: A pose is re-sent when its camera centre moved more than this (metres).
POSE_EPS_M = 1e-4
POSE_EPS_ROT = 1e-4
#: The current camera's frustum, relative to the keyframes' (AppConfig.frustum_scale).
CURRENT_FRUSTUM_SCALE = 1.5
GRID_CELL_COLOUR = (205, 205, 205)
GRID_SECTION_COLOUR = (150, 150, 150)


@dataclass
class _Chunk:
    """What the browser holds for one chunk, and its colours per mode."""

    centers: np.ndarray  # [n, 3] float32
    covariances: np.ndarray  # [n, 3, 3] float32, the map's (styled when sent)
    opacities: np.ndarray  # [n] float32
    rgb: np.ndarray  # [n, 3] float32
    labels: np.ndarray  # [n] int64
    frame_id: np.ndarray  # [n] int64
    sample: np.ndarray | None = None  # [m, 3] some of the means (where the map lies: Bounds)
    handle: Any = None
    capacity: int = 0  # splats in its node, the invisible padding included
    colour_words: dict[str, np.ndarray] = field(default_factory=dict)  # mode -> [n] uint32

    def __len__(self) -> int:
        return int(self.centers.shape[0])


@dataclass(frozen=True)
class ChunkView:
    """A read-only look at one chunk: copies of what the browser holds, and its node."""

    rgb: np.ndarray  # [n, 3] float32
    opacities: np.ndarray  # [n] float32
    labels: np.ndarray  # [n] int64
    frame_id: np.ndarray  # [n] int64
    colours: np.ndarray  # [n] uint32 the colour words shown now (see pack_rgba)
    cached_modes: tuple[str, ...]  # colour modes whose words are cached
    node: Any  # the viser splat handle /splats/<c> (its ``buffer`` and ``visible``)


@dataclass(frozen=True)
class SceneUpdateStats:
    """What one scene update sent."""

    chunks_sent: int
    chunks_removed: int
    splats_sent: int

    @property
    def splat_bytes(self) -> int:
        return 32 * self.splats_sent


LAYERS = ("splats", "keyframes", "current", "estimated", "reference", "grid")


class SceneSync:
    """Keeps a viser scene in step with the worker's snapshots.

    scene: a ``viser.SceneApi`` (``server.scene``, shared by every browser tab and
    replayed to new ones). palette: [C, 3] uint8 class colours. num_frames: the sequence
    length (normalises the age colouring, so cached colours stay valid).
    """

    def __init__(self, scene: Any, config: AppConfig, palette: np.ndarray, num_frames: int) -> None:
        assert palette.ndim == 2 and palette.shape[1] == 3, palette.shape
        self._scene = scene
        self._config = config
        self._palette = np.asarray(palette, dtype=np.uint8)
        self._num_frames = max(int(num_frames), 1)
        self._index = ChunkIndex(config.chunk_frames)
        self._lock = threading.RLock()
        self._chunks: dict[int, _Chunk] = {}
        self._spare: dict[int, tuple[Any, int]] = {}  # chunk -> (its node, all padding; capacity)
        self._mode = config.colour_mode
        self._visible = {name: True for name in LAYERS}
        self._keyframes: dict[int, tuple[Any, np.ndarray]] = {}  # frame -> (handle, T sent)
        self._current: Any = None
        self._traj_sent: dict[str, dict[int, np.ndarray]] = {"estimated": {}, "reference": {}}
        self._traj_handles: dict[str, dict[int, Any]] = {"estimated": {}, "reference": {}}
        self._camera_model = (1.0, 4.0 / 3.0)  # (vertical fov in radians, aspect)
        self._style = ("Gaussians", 1.0)  # (shape, scale)
        self._grid: Any = None
        self._grid_key: tuple[float, np.ndarray, float] | None = None  # (floor height, centre, size) sent

    # -- bookkeeping ---------------------------------------------------------------
    @property
    def chunk_index(self) -> ChunkIndex:
        return self._index

    @property
    def colour_mode(self) -> str:
        return self._mode

    @property
    def num_splats(self) -> int:
        with self._lock:
            return sum(len(c) for c in self._chunks.values())

    def chunk_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._chunks)

    def spare_chunk_ids(self) -> list[int]:
        """Chunks whose node is there, all padding, for Gaussians still to come."""
        with self._lock:
            return sorted(self._spare)

    def spare_node(self, chunk: int) -> Any:
        """The viser splat handle of a spare chunk's node (KeyError when it has none)."""
        with self._lock:
            return self._spare[chunk][0]

    @property
    def browser_splats(self) -> int:
        """How many splats the browser holds, the invisible padding included (viser's
        renderer re-sorts from scratch whenever this changes)."""
        with self._lock:
            return sum(c.capacity for c in self._chunks.values()) + sum(cap for _, cap in self._spare.values())

    def chunk(self, chunk: int) -> ChunkView:
        """What the browser holds for chunk ``chunk`` (KeyError when it holds none)."""
        with self._lock:
            c = self._chunks[chunk]
            return ChunkView(
                rgb=c.rgb.copy(), opacities=c.opacities.copy(), labels=c.labels.copy(), frame_id=c.frame_id.copy(),
                colours=self._colour_words(c, self._mode).copy(), cached_modes=tuple(sorted(c.colour_words)), node=c.handle,
            )

    @property
    def palette(self) -> np.ndarray:
        """The class colours of the Semantic mode. [C, 3] uint8"""
        return self._palette.copy()

    def keyframe_node(self, frame: int) -> Any:
        """The viser frustum handle of keyframe ``frame`` (KeyError when there is none)."""
        with self._lock:
            return self._keyframes[frame][0]

    def trajectory_nodes(self, kind: str) -> dict[int, Any]:
        """Trajectory chunk id -> its viser line-segment handle, for ``estimated`` or ``reference``."""
        with self._lock:
            return dict(self._traj_handles[kind])

    def set_num_frames(self, num_frames: int) -> None:
        with self._lock:
            self._num_frames = max(int(num_frames), 1)
            for c in self._chunks.values():
                c.colour_words.pop("Age", None)

    @property
    def camera_fov(self) -> float:
        """Vertical field of view of the sequence's camera, radians."""
        with self._lock:
            return self._camera_model[0]

    def set_camera_model(self, K: np.ndarray, width: int, height: int) -> None:
        """Intrinsics of the frustums. K [3, 3]."""
        assert K.shape == (3, 3), K.shape
        fov = 2.0 * float(np.arctan2(height / 2.0, K[1, 1]))
        with self._lock:
            self._camera_model = (fov, width / height)

    def set_world_up(self, up: np.ndarray) -> None:
        """The browser's up direction (see :func:`app.camera.world_up`). [3]"""
        self._scene.set_up_direction(tuple(float(x) for x in up))

    # -- splats --------------------------------------------------------------------
    def _colour_words(self, c: _Chunk, mode: str) -> np.ndarray:
        words = c.colour_words.get(mode)
        if words is None:
            if mode == "RGB":
                rgb = c.rgb
            elif mode == "Semantic":
                rgb = palette_colours(c.labels, self._palette)
            elif mode == "Opacity":
                rgb = colormap(c.opacities)
            elif mode == "Age":
                rgb = colormap(c.frame_id.astype(np.float32) / max(self._num_frames - 1, 1))
            else:
                raise ValueError(f"colour mode {mode!r}: expected one of {', '.join(COLOUR_MODES)}")
            words = pack_rgba(rgb, c.opacities)
            c.colour_words[mode] = words
        return words

    def _styled(self, c: _Chunk) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Chunk ``c``'s centres [m, 3], covariances [m, 3, 3] and colour words [m] as the
        style shows them, padded to its capacity m."""
        shape, scale = self._style
        min_std = self._config.min_splat_std_m
        return padded(
            c.centers, styled_covariances(c.covariances, shape, scale, min_std),
            styled_colours(self._colour_words(c, self._mode), shape), c.capacity, min_std,
        )

    def _add_splat_node(self, cid: int, c: _Chunk) -> Any:
        """A splat node for chunk ``cid`` in the current colour mode and style (one message)."""
        centers, cov, words = self._styled(c)
        rgba = words.view(np.uint8).reshape(len(words), 4)
        return self._scene.add_gaussian_splats(
            f"/splats/{cid}",
            centers=centers,
            covariances=cov,
            rgbs=rgba[:, :3],
            opacities=rgba[:, 3:4],
            visible=self._visible["splats"],
        )

    def update_chunks(self, chunks: np.ndarray, snapshot: Any) -> SceneUpdateStats:
        """Replace the content of ``chunks`` [K] by the snapshot's Gaussians in them.

        The snapshot must hold every Gaussian of those chunks (the worker takes it with
        ``frame_ids=chunk_index.frame_ids_of(chunks)``); a chunk with none left is removed.
        """
        chunks = np.unique(np.asarray(chunks, dtype=np.int64))
        n = int(snapshot.means.shape[0])
        assert snapshot.means.shape == (n, 3) and snapshot.covariances.shape == (n, 3, 3), (
            snapshot.means.shape,
            snapshot.covariances.shape,
        )
        rows = self._index.split(snapshot.frame_id)
        stray = set(rows) - set(int(c) for c in chunks)
        if stray:
            raise ValueError(f"snapshot holds Gaussians of chunks {sorted(stray)} that were not asked for ({chunks.tolist()})")
        sent = removed = splats = 0
        with self._lock:
            for cid in chunks.tolist():
                idx = rows.get(cid)
                old = self._chunks.get(cid)
                if idx is None or idx.size == 0:
                    if old is not None:  # its node stays, all padding, for the chunk to refill
                        old.handle.buffer = padding_buffer(old.capacity, self._config.min_splat_std_m)
                        self._spare[cid] = (old.handle, old.capacity)
                        del self._chunks[cid]
                        removed += 1
                    continue
                centers = np.ascontiguousarray(snapshot.means[idx], dtype=np.float32)
                c = _Chunk(
                    centers=centers,
                    sample=bounds_sample(centers),
                    covariances=np.asarray(snapshot.covariances[idx], dtype=np.float32),
                    opacities=np.asarray(snapshot.opacities[idx], dtype=np.float32),
                    rgb=np.asarray(snapshot.rgb[idx], dtype=np.float32),
                    labels=np.asarray(snapshot.labels[idx], dtype=np.int64),
                    frame_id=np.asarray(snapshot.frame_id[idx], dtype=np.int64),
                )
                node = (old.handle, old.capacity) if old is not None else self._spare.pop(cid, None)
                if node is None:
                    node = self._reserve(cid, len(c))
                if len(c) <= node[1]:
                    c.handle, c.capacity = node
                    c.handle.buffer = pack_splats(*self._styled(c))
                else:
                    node[0].remove()
                    c.capacity = room_for(len(c))
                    c.handle = self._add_splat_node(cid, c)
                self._chunks[cid] = c
                sent += 1
                splats += len(c)
        return SceneUpdateStats(chunks_sent=sent, chunks_removed=removed, splats_sent=splats)

    def _reserve(self, cid: int, n: int) -> tuple[Any, int]:
        """Make empty nodes for chunk ``cid`` (which needs ``n`` splats) and the chunks after
        it that have none, RESERVE_CHUNKS in all, each with room for the largest of ``n`` and
        the recent chunks; returns ``cid``'s (node, capacity)."""
        recent = [len(c) for k, c in self._chunks.items() if cid - RESERVE_CHUNKS <= k < cid]
        capacity = room_for(max([n] + recent))
        min_std = self._config.min_splat_std_m
        centers, cov, words = padding_splat(min_std)
        rgba = words.view(np.uint8).reshape(1, 4)
        # A node is made with one splat and then given its buffer: viser would pack every
        # padding splat it is given (a float16 conversion each), the buffer is one packed
        # row repeated.
        empty = padding_buffer(capacity, min_std)
        for k in range(cid, cid + RESERVE_CHUNKS):
            if k in self._chunks or k in self._spare:
                continue
            handle = self._scene.add_gaussian_splats(
                f"/splats/{k}", centers=centers, covariances=cov, rgbs=rgba[:, :3], opacities=rgba[:, 3:4],
                visible=self._visible["splats"],
            )
            handle.buffer = empty
            self._spare[k] = (handle, capacity)
        return self._spare.pop(cid)

    def set_colour_mode(self, mode: str) -> SceneUpdateStats:
        """Recolour every chunk from its cached colours (computed once per chunk and mode)."""
        if mode not in COLOUR_MODES:
            raise ValueError(f"colour mode {mode!r}: expected one of {', '.join(COLOUR_MODES)}")
        splats = 0
        with self._lock:
            if mode == self._mode:
                return SceneUpdateStats(0, 0, 0)
            self._mode = mode
            for c in self._chunks.values():
                buf = c.handle.buffer.copy()
                buf[: len(c), 7] = styled_colours(self._colour_words(c, mode), self._style[0])
                c.handle.buffer = buf
                splats += len(c)
        return SceneUpdateStats(chunks_sent=len(self._chunks), chunks_removed=0, splats_sent=splats)

    @property
    def splat_style(self) -> tuple[str, float]:
        """(shape, scale) of the splats shown: see :func:`app.splats.styled_covariances`."""
        with self._lock:
            return self._style

    def set_splat_style(self, shape: str, scale: float) -> SceneUpdateStats:
        """Re-send every chunk in another shape / size."""
        if shape not in SPLAT_SHAPES:
            raise ValueError(f"splat shape {shape!r}: expected one of {', '.join(SPLAT_SHAPES)}")
        splats = 0
        with self._lock:
            if (shape, float(scale)) == self._style:
                return SceneUpdateStats(0, 0, 0)
            self._style = (shape, float(scale))
            for c in self._chunks.values():
                c.handle.buffer = pack_splats(*self._styled(c))
                splats += len(c)
        return SceneUpdateStats(chunks_sent=len(self._chunks), chunks_removed=0, splats_sent=splats)

    def bounds(self) -> Bounds | None:
        """Where the splats lie (None when there are none)."""
        with self._lock:
            return Bounds.of([(c.sample, len(c)) for c in self._chunks.values() if c.sample is not None])

    # -- the ground grid ----------------------------------------------------------
    def update_grid(self, up: np.ndarray) -> bool:
        """A grid in the plane perpendicular to ``up`` [3] at the floor's height (the lowest
        of the splats), under the map; re-sent only when the map outgrew it or the floor
        moved. Returns whether it was sent."""
        b = self.bounds()
        if b is None:
            return False
        up = np.asarray(up, dtype=np.float64)
        corners = np.array([[x, y, z] for x in (b.lo[0], b.hi[0]) for y in (b.lo[1], b.hi[1]) for z in (b.lo[2], b.hi[2])])
        floor = float((corners @ up).min())
        centre = b.centre - (float(b.centre @ up) - floor) * up
        extent = b.hi - b.lo
        size = float(np.ceil(np.linalg.norm(extent - (extent @ up) * up) + 1.0))
        with self._lock:
            key = self._grid_key
            if key is not None and abs(key[0] - floor) < 0.05 and size <= key[2] and np.linalg.norm(key[1] - centre) < 0.25 * key[2]:
                return False
            if self._grid is not None:
                self._grid.remove()
            self._grid = self._scene.add_grid(
                "/grid", width=size, height=size, plane="xy", cell_size=0.25 if size <= 8 else 1.0,
                section_size=1.0 if size <= 8 else 5.0, cell_color=GRID_CELL_COLOUR, section_color=GRID_SECTION_COLOUR,
                shadow_opacity=0.0, wxyz=_rotation_z_to(up), position=tuple(float(x) for x in centre),
                visible=self._visible["grid"],
            )
            self._grid_key = (floor, centre, size)
        return True

    # -- cameras and trajectories ---------------------------------------------------
    def update_keyframes(self, poses: dict[int, np.ndarray], thumbnails: dict[int, np.ndarray]) -> int:
        """Frustums of the keyframes {frame: T_world_camera [4, 4]}; returns how many were sent.

        New keyframes get a frustum with their thumbnail (uint8 [h, w, 3]); moved ones are
        moved; keyframes no longer listed are removed.
        """
        sent = 0
        with self._lock:
            fov, aspect = self._camera_model
            for f in [f for f in self._keyframes if f not in poses]:
                self._keyframes.pop(f)[0].remove()
            for f, T in poses.items():
                T = np.asarray(T, dtype=np.float64)
                known = self._keyframes.get(f)
                if known is not None and not _pose_moved(known[1], T):
                    continue
                wxyz, position = T_to_wxyz_position(T)
                if known is None:
                    handle = self._scene.add_camera_frustum(
                        f"/keyframes/{f}",
                        fov=fov,
                        aspect=aspect,
                        scale=self._config.frustum_scale,
                        color=KEYFRAME_COLOUR,
                        thickness=1.5,
                        thickness_units="screen",
                        image=thumbnails.get(f),
                        jpeg_quality=80,
                        wxyz=wxyz,
                        position=position,
                        visible=self._visible["keyframes"],
                    )
                else:
                    handle = known[0]
                    handle.wxyz = wxyz
                    handle.position = position
                self._keyframes[f] = (handle, T.copy())
                sent += 1
        return sent

    def keyframe_pose(self, frame: int) -> np.ndarray | None:
        """T_world_camera [4, 4] of keyframe ``frame`` as last sent (None when unknown)."""
        with self._lock:
            known = self._keyframes.get(int(frame))
            return None if known is None else known[1].copy()

    @property
    def grid_node(self) -> Any:
        """The viser grid handle of the ground grid (None before the map has splats)."""
        with self._lock:
            return self._grid

    def keyframe_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._keyframes)

    def update_current_camera(self, T_world_camera: np.ndarray) -> None:
        """Move the highlighted current-camera frustum. [4, 4]"""
        wxyz, position = T_to_wxyz_position(T_world_camera)
        with self._lock:
            if self._current is None:
                fov, aspect = self._camera_model
                self._current = self._scene.add_camera_frustum(
                    "/current",
                    fov=fov,
                    aspect=aspect,
                    scale=CURRENT_FRUSTUM_SCALE * self._config.frustum_scale,
                    color=CURRENT_COLOUR,
                    thickness=3.0,
                    thickness_units="screen",
                    wxyz=wxyz,
                    position=position,
                    visible=self._visible["current"],
                )
            else:
                self._current.wxyz = wxyz
                self._current.position = position

    def update_trajectory(self, kind: str, poses: dict[int, np.ndarray]) -> int:
        """Polyline of camera centres {frame: T_world_camera [4, 4]}, chunked by frame.

        Only chunks with a new or moved pose are re-sent; returns how many were sent.
        """
        assert kind in TRAJECTORY_COLOURS, kind
        k = self._index.chunk_frames
        with self._lock:
            sent_poses = self._traj_sent[kind]
            dirty: set[int] = set()
            for f, T in poses.items():
                p = np.asarray(T, dtype=np.float64)[:3, 3]
                old = sent_poses.get(f)
                if old is None or np.linalg.norm(old - p) > POSE_EPS_M:
                    sent_poses[f] = p.copy()
                    dirty.add(f // k)
                    if f % k == 0:  # the segment into this frame belongs to the previous chunk
                        dirty.add(f // k - 1)
            for f in [f for f in sent_poses if f not in poses]:
                del sent_poses[f]
                dirty.update({f // k, f // k - 1})
            handles = self._traj_handles[kind]
            resend = sorted(d for d in dirty if d >= 0)
            for cid in resend:
                frames = [f for f in range(cid * k, (cid + 1) * k + 1) if f in sent_poses]
                old = handles.pop(cid, None)
                if old is not None:
                    old.remove()
                if len(frames) < 2:
                    continue
                pts = np.stack([sent_poses[f] for f in frames]).astype(np.float32)
                segments = np.stack([pts[:-1], pts[1:]], axis=1)  # [S, 2, 3]
                handles[cid] = self._scene.add_line_segments(
                    f"/trajectory/{kind}/{cid}",
                    points=segments,
                    colors=TRAJECTORY_COLOURS[kind],
                    thickness=3.0,
                    thickness_units="screen",
                    visible=self._visible[kind],
                )
            return len(resend)

    # -- layers and reset -----------------------------------------------------------
    def set_layer_visible(self, layer: str, visible: bool) -> None:
        """Show or hide one of :data:`LAYERS` for every tab."""
        if layer not in LAYERS:
            raise ValueError(f"layer {layer!r}: expected one of {', '.join(LAYERS)}")
        with self._lock:
            self._visible[layer] = bool(visible)
            if layer == "splats":
                handles = [c.handle for c in self._chunks.values()] + [h for h, _ in self._spare.values()]
            elif layer == "keyframes":
                handles = [h for h, _ in self._keyframes.values()]
            elif layer == "current":
                handles = [self._current] if self._current is not None else []
            elif layer == "grid":
                handles = [self._grid] if self._grid is not None else []
            else:
                handles = list(self._traj_handles[layer].values())
            for h in handles:
                h.visible = bool(visible)

    def layer_visible(self, layer: str) -> bool:
        with self._lock:
            return self._visible[layer]

    def clear(self) -> None:
        """Remove every node this object added."""
        with self._lock:
            for c in self._chunks.values():
                c.handle.remove()
            self._chunks.clear()
            for h, _ in self._spare.values():
                h.remove()
            self._spare.clear()
            for h, _ in self._keyframes.values():
                h.remove()
            self._keyframes.clear()
            if self._current is not None:
                self._current.remove()
                self._current = None
            if self._grid is not None:
                self._grid.remove()
                self._grid, self._grid_key = None, None
            for kind in self._traj_handles:
                for h in self._traj_handles[kind].values():
                    h.remove()
                self._traj_handles[kind].clear()
                self._traj_sent[kind].clear()


def _pose_moved(T_old: np.ndarray, T_new: np.ndarray) -> bool:
    dt = np.linalg.norm(T_old[:3, 3] - T_new[:3, 3])
    dr = np.abs(T_old[:3, :3] - T_new[:3, :3]).max()
    return bool(dt > POSE_EPS_M or dr > POSE_EPS_ROT)


def _rotation_z_to(up: np.ndarray) -> tuple[float, float, float, float]:
    """wxyz of a rotation taking the z axis to ``up`` [3] (the grid's plane normal)."""
    z = up / np.linalg.norm(up)
    x = np.cross(np.eye(3)[int(np.argmin(np.abs(z)))], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    return tuple(float(v) for v in rotmat_to_quat(torch.from_numpy(R)).reshape(4).numpy())
