"""Camera tracking: Open3D RGB-D odometry with keyframes, loop closure and a pose graph.

The SLAM system calls :meth:`Tracker.track` once per frame, in order. Two trackers:

- ``open3d`` (default): tensor RGB-D odometry (``o3d.t.pipelines.odometry``, point-to-plane
  or hybrid, multi-scale) of every frame against the current keyframe, initialised with a
  constant-velocity guess. A frame becomes a keyframe when it moved far enough from the
  keyframe (translation / rotation thresholds, a maximum frame gap) or its overlap with it
  dropped. Each new keyframe gets an odometry edge to the previous one (its tracking
  estimate, optionally re-registered) and is registered to nearby earlier keyframes (by
  camera distance and viewing angle): a candidate edge is kept when the registration
  finds enough correspondences (``info[5, 5] / (W * H)`` of Open3D's information matrix,
  the fraction of pixels with a correspondence) and moves the current estimate by no more
  than the drift plausible over the path between the two keyframes; a loop-closure
  candidate must also pass a forward-backward check (registering the old keyframe back
  onto the new one lands on the same relative pose). An accepted edge to a keyframe at
  least ``loop_min_keyframe_gap`` keyframes back is a loop closure. The pose graph over
  keyframes (Open3D ``PoseGraph`` + Levenberg-Marquardt ``global_optimization``) is solved
  after every accepted loop closure and, once there are more than
  ``pose_graph_min_keyframes`` keyframes, after every new keyframe. Non-keyframes store
  their pose relative to their keyframe, so they follow it when it is corrected. A new
  keyframe's registrations to earlier keyframes may run in a background thread
  (``edge_search``); the next frame then adds their edges after its own odometry, and
  :meth:`Tracker.finish` adds the last keyframe's at the end of a sequence.
  A registration passes when enough pixels are inliers, counted over all pixels or over
  the pixels with usable depth (so a view of a far wall, most of it beyond
  ``depth_max``, is not lost for what the sensor could not see). **Relocalisation**: a
  frame that registers neither to the keyframe nor to the previous frame, and every
  frame after a lost one, is registered to the latest keyframe, to the keyframes nearest
  the last good pose and to those with the most ORB matches anywhere in the map, from the
  pose prior and from an ORB + PnP-RANSAC guess; a result counts only if its pose also
  explains enough ORB matches (walls and floors let dense registration converge to wrong
  poses with a fair inlier fraction). The relocalised frame becomes a keyframe with an
  edge to the keyframe it was found against.
- ``gt``: the dataset's poses (``frame.T_world_camera``), for ablations and trusted poses.

Open3D's convention, used throughout: registering source frame s to target frame t gives
``T_t_s`` with ``p_t = T_t_s @ p_s``; a pose-graph node holds ``T_world_node``; an edge
(source s, target t) holds ``T_t_s``.

Failures are reported, never silently accepted: a frame with too little valid depth, a
failed or implausible registration, a pose graph that does not converge (non-finite or
jumping poses) give ``TrackResult.ok = False`` (or, for the graph, keep the previous poses
and say so in ``message``) with the frame index in the message; refined poses fed back
through :meth:`Tracker.apply_refined_poses` that are not finite rigid transforms raise
:class:`~gs4.errors.TrackingError` and change nothing.
"""

from __future__ import annotations

import abc
import math
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from gs4.camera import is_rigid
from gs4.data.frame import Frame, rgb_to_uint8
from gs4.errors import ConfigError, TrackingError

__all__ = [
    "TrackerConfig",
    "TrackResult",
    "Tracker",
    "Open3DTracker",
    "GroundTruthTracker",
    "make_tracker",
    "pose_change",
]


@dataclass
class TrackerConfig:
    """Settings of the tracker (``tracker:`` in the system config)."""

    #: ``open3d``: RGB-D odometry + keyframes + loop closure; ``gt``: the dataset's poses.
    kind: Literal["open3d", "gt"] = "open3d"
    #: Odometry residual: hybrid (depth + intensity) or point-to-plane (depth only, ~1.45x
    #: faster). Point-to-plane slides along planar, noisy scenes (walls, floors): on the
    #: held-out synthetic sequences with Kinect-like depth it lost 10-30 cm in a few frames
    #: where hybrid stayed below 1 cm per frame.
    method: Literal["point_to_plane", "hybrid"] = "hybrid"
    #: Iterations per pyramid level, coarse to fine, for frame-to-keyframe tracking.
    iterations: tuple[int, ...] = (10, 5, 3)
    #: Iterations per level (coarse to fine) for registrations to earlier keyframes
    #: (nearby and loop-closure candidates, whose initial guess carries the drift).
    keyframe_iterations: tuple[int, ...] = (20, 10, 5)
    #: A pyramid level stops early once one iteration changes both the inlier RMSE and the
    #: inlier fraction by less than this relative amount (Open3D's default, 1e-6, runs
    #: every iteration).
    convergence_relative_change: float = 1e-6
    #: Frame-to-keyframe tracking (and its fallback to the previous frame) registers every
    #: ``track_scale``-th pixel in both directions (1: all pixels; 2: a quarter of them).
    #: 2 is not the default: on training seeds 20-26 (320x240) it cut the tracker's time by
    #: about a third but raised ATE on 6 of 7 seeds (seed 24: 2.1 -> 8.4 cm), also with a
    #: full-resolution iteration after it on every frame. The speed-ups that kept accuracy
    #: better (``keyframe_scale``, ``loop_cooldown_keyframes``, 2 finest iterations) are in
    #: static_configs/gs4_fast_tracking.yaml; README, "Tracking", has the figures.
    track_scale: int = 1
    #: With ``track_scale`` > 1, the subsampled estimate is then refined at full resolution
    #: with these iterations per level (coarse to fine; 0 skips a level; empty: not refined).
    track_refine_iterations: tuple[int, ...] = ()
    #: Registrations to earlier keyframes (candidates and their backward check) likewise.
    keyframe_scale: int = 1
    #: Re-register at full resolution, from their estimate, with these iterations per level
    #: (coarse to fine, 0 skips a level): every new keyframe's edge to the previous keyframe,
    #: and, when ``keyframe_scale`` > 1, every candidate edge that passed its tests at that
    #: scale. Empty keeps the estimates.
    edge_refine_iterations: tuple[int, ...] = ()
    #: Depth beyond this (metres) is ignored by the odometry (the Kinect-like sensor of the
    #: synthetic scenes reaches 4-6 m; with 4.0, held-out seed 1000002 facing a far wall kept
    #: under 20 % of its pixels and was lost; with loop closure, 6.0 against 4.0 changed ATE on
    #: ICL and held-out seeds 1000000 / 1000001 by <= 0.03 cm).
    depth_max: float = 6.0
    #: Correspondences farther apart than this (metres) are outliers.
    depth_outlier_trunc: float = 0.07
    depth_huber_delta: float = 0.05
    intensity_huber_delta: float = 0.1
    #: A frame needs at least this fraction of pixels with valid depth to be tracked.
    min_valid_depth_fraction: float = 0.05
    #: Registration accepted when at least this fraction of source pixels are inliers ...
    min_fitness: float = 0.15
    #: ... or when at least this fraction of the source's *usable* pixels (valid depth
    #: within ``depth_max``) are inliers and at least ``min_fitness_floor`` of all pixels
    #: are. Facing a far wall, most depth lies beyond ``depth_max``: the inlier fraction of
    #: all pixels then stays low however well the rest registers (held-out seed 1000002
    #: was lost at frame 48 with 0.139 of all pixels, median depth 4.6 m).
    min_usable_fitness: float = 0.35
    min_fitness_floor: float = 0.05
    #: Largest plausible motion between consecutive frames (hand-held at 30 fps moves
    #: 1-3 cm and 0.5-2 degrees per frame; anything beyond these is a failed registration).
    max_translation_per_frame_m: float = 0.25
    max_rotation_per_frame_deg: float = 30.0
    #: A frame becomes a keyframe when it moved this far from the keyframe ...
    keyframe_translation_m: float = 0.1
    keyframe_rotation_deg: float = 10.0
    #: ... or this many frames passed ...
    keyframe_max_gap: int = 10
    #: ... or its inlier fraction against the keyframe fell below this fraction of the
    #: first frame's inlier fraction against it (relative, because the absolute value
    #: mostly measures depth noise: 0.4-0.7 between neighbouring frames of a Kinect-like
    #: sensor at 2-4 m, near 1 on clean depth).
    keyframe_fitness_drop: float = 0.7
    #: Loop-closure / nearby-keyframe candidates: camera centres within this distance ...
    loop_search_radius_m: float = 1.0
    #: ... and optical axes within this angle.
    loop_max_angle_deg: float = 45.0
    #: An accepted edge to a keyframe at least this many keyframes back is a loop closure.
    loop_min_keyframe_gap: int = 5
    #: Registrations tried per new keyframe against old (loop) and recent (local) keyframes.
    loop_max_candidates: int = 2
    local_edges: int = 1
    #: After a keyframe closed a loop, this many following keyframes try no loop candidates
    #: (the region is already tied to the graph; their local edges are still tried).
    loop_cooldown_keyframes: int = 0
    #: Drop a loop candidate (one of the ``loop_max_candidates`` best) that already has an
    #: edge to one of the new keyframe's last ``loop_skip_linked`` predecessor keyframes:
    #: their odometry chain already ties the new keyframe to it, and a camera lingering near
    #: old keyframes would otherwise re-register the same pairs (forward and backward) at
    #: every keyframe. Dropped candidates are not replaced. 0 turns it off. Training seeds
    #: 20-27, 240 frames: 0 / 1 / 3 gave mean ATE 2.48 / 2.51 / 2.50 cm (median 0.63 /
    #: 0.64 / 0.63) at 60.6 / 50.3 / 45.3 ms per frame (README, "Tracking").
    loop_skip_linked: int = 3
    #: Where each new keyframe's registrations to earlier keyframes run (the nearby and
    #: loop-closure candidates with their checks, about a third of the tracker's work with
    #: loop closure on ICL). ``background``: in a thread, as SLAM back-ends do, instead of inside
    #: that frame's ``track`` call; the next ``track`` call waits for them after its own
    #: odometry, then adds their edges and solves the pose graph, so the result does not
    #: depend on timing (the same edges as ``inline``, entering the graph one frame later;
    #: :meth:`Tracker.finish` adds the last keyframe's). In the SLAM system the search then
    #: overlaps the frame's prediction and mapping. ``inline``: inside ``track``. ``auto``:
    #: ``background`` when the process may use at least 2 cores, else ``inline`` (on one core
    #: nothing can overlap). On 2 cores, ICL in the SLAM system, 320x240, 1 iteration, the
    #: thread cut tracking from 40-43 to 27-29 ms per frame (p95 143-155 -> 38-41 ms); the
    #: whole run's wall time changed by -1.6 to +2.4 s of 51-55 s over 7 interleaved pairs,
    #: +0.3 s on average (README, "Tracking").
    edge_search: Literal["auto", "background", "inline"] = "auto"
    #: An edge is kept when info[5, 5] / (W * H) (fraction of pixels with a correspondence)
    #: exceeds this.
    edge_min_overlap: float = 0.3
    #: A candidate edge may differ from the current estimate by at most the drift the
    #: tracker can have gathered between the two keyframes: this floor plus the per-metre
    #: rate times the path length between them (odometry drifts ~1-2 % of the distance
    #: travelled; a registration that moves the estimate farther converged wrongly).
    loop_max_correction_m: float = 0.03
    loop_max_correction_deg: float = 1.0
    loop_correction_per_m: float = 0.03
    loop_correction_deg_per_m: float = 1.0
    #: Forward-backward check of every loop-closure candidate (``loop_min_keyframe_gap`` or
    #: more keyframes back): the old keyframe is registered back onto the new one, starting
    #: from the inverse of the forward result, and the edge is dropped when the two disagree
    #: by more than either bound (a wrong local minimum of the dense odometry is rarely the
    #: same from both sides; 0 and 0 switch the check off). Measured on training seeds 20-23
    #: (320x240): right edges disagree by 0.16 cm / 0.05 degrees (median), the wrong loop
    #: closures of seed 23 (3-9 cm, 1.2-3.4 degrees off) by 1.0-9.9 cm and 0.46-4.6 degrees.
    #: ATE over training seeds 20-27 without / with the check: README, "Tracking".
    edge_max_fb_error_m: float = 0.0075
    edge_max_fb_error_deg: float = 0.3
    #: Global pose-graph optimisation after every new keyframe once there are more than
    #: this many keyframes (and after every accepted loop closure regardless).
    pose_graph_min_keyframes: int = 25
    pose_graph_preference_loop_closure: float = 2.0
    pose_graph_edge_prune_threshold: float = 0.25
    pose_graph_max_iterations: int = 100
    #: A solve that moves any keyframe farther than this is treated as not converged.
    pose_graph_max_correction_m: float = 0.5
    #: Keyframes moved less than both of these are not reported as corrected.
    correction_report_m: float = 1e-4
    correction_report_deg: float = 0.01
    #: Start the trajectory at the first frame's ground-truth pose when it has one
    #: (otherwise at the identity).
    anchor_first_to_gt: bool = True
    #: Relocalisation, for a frame that cannot be registered to the keyframe or the
    #: previous frame, and for every frame after a lost one: it is registered to the
    #: latest keyframe, to this many keyframes nearest the last good pose and to this many
    #: with the most ORB matches (anywhere in the map), each from the pose prior and from
    #: an ORB + PnP-RANSAC guess; a result must also explain ``pnp_min_inliers`` ORB
    #: matches. The recovered frame becomes a keyframe. 0 turns relocalisation off.
    relocalise_candidates: int = 3
    #: ORB features per image, the matches a relocalisation must explain and the
    #: reprojection error (pixels) that counts as explained.
    orb_features: int = 800
    pnp_min_inliers: int = 25
    pnp_reprojection_px: float = 3.0
    #: Open3D (TBB) worker threads.
    num_threads: int = 2


@dataclass
class TrackResult:
    """What :meth:`Tracker.track` returns for one frame.

    T_world_camera [4, 4] float64 is the frame's pose (the best guess, a constant-velocity
    prediction, when ``ok`` is False). ``corrections`` maps frame indices of keyframes moved
    by the pose graph to their corrected ``T_world_camera`` [4, 4]; ``correction_sizes``
    gives how much each moved (translation metres, rotation degrees).
    """

    T_world_camera: np.ndarray
    ok: bool
    message: str
    is_keyframe: bool
    corrections: dict[int, np.ndarray] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    frame_index: int = -1
    correction_sizes: dict[int, tuple[float, float]] = field(default_factory=dict)
    #: Accepted loop closures of this step, as (new keyframe, old keyframe) frame indices.
    loop_closures: list[tuple[int, int]] = field(default_factory=list)
    #: Inlier fraction of the frame's registration (1.0 for the gt tracker).
    fitness: float = 0.0


def pose_change(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (metres) and rotation (degrees) between two poses [4, 4]."""
    d = np.linalg.inv(T_a) @ T_b
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(np.arccos(cos)))


def _check_pose_input(index: int, T: Any) -> np.ndarray:
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not is_rigid(arr):
        raise TrackingError(
            f"frame {index}: refined T_world_camera must be a finite rigid [4, 4] transform, got "
            f"{'shape ' + str(list(arr.shape)) if arr.shape != (4, 4) else np.array2string(arr, precision=4)}"
        )
    return arr


def _orthonormalise(T: np.ndarray) -> np.ndarray:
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


def _gray(rgb: np.ndarray) -> np.ndarray:
    """[H, W, 3] float RGB in [0, 1] -> [H, W] uint8 grey (ITU-R 601 weights, as OpenCV)."""
    g = rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114
    return (np.clip(g, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _use_background_search(config: TrackerConfig) -> bool:
    """Whether the edge search runs in a thread (``edge_search``; ``auto``: when the process may use 2 cores or more)."""
    if config.edge_search != "auto":
        return config.edge_search == "background"
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return cores >= 2


def _validate_config(config: TrackerConfig) -> None:
    positive = [
        "depth_max",
        "depth_outlier_trunc",
        "depth_huber_delta",
        "intensity_huber_delta",
        "max_translation_per_frame_m",
        "max_rotation_per_frame_deg",
        "keyframe_translation_m",
        "keyframe_rotation_deg",
        "keyframe_max_gap",
        "loop_search_radius_m",
        "loop_max_angle_deg",
        "loop_max_correction_m",
        "loop_max_correction_deg",
        "loop_correction_per_m",
        "loop_correction_deg_per_m",
        "pose_graph_max_iterations",
        "pose_graph_max_correction_m",
        "pnp_reprojection_px",
        "num_threads",
        "convergence_relative_change",
    ]
    for name in positive:
        v = getattr(config, name)
        if not v > 0:
            raise ConfigError(f"tracker.{name}: must be positive, got {v!r}")
    for name in ("edge_max_fb_error_m", "edge_max_fb_error_deg"):
        v = getattr(config, name)
        if not v >= 0:
            raise ConfigError(f"tracker.{name}: must be >= 0 (0 = no forward-backward check), got {v!r}")
    for name in ("min_valid_depth_fraction", "min_fitness", "min_usable_fitness", "min_fitness_floor", "keyframe_fitness_drop", "edge_min_overlap"):
        v = getattr(config, name)
        if not 0.0 <= v <= 1.0:
            raise ConfigError(f"tracker.{name}: must lie in [0, 1], got {v!r}")
    for name in ("iterations", "keyframe_iterations"):
        v = tuple(getattr(config, name))
        if not v or any((not isinstance(k, int)) or k <= 0 for k in v):
            raise ConfigError(f"tracker.{name}: must be a non-empty list of positive integers (coarse to fine), got {list(v)!r}")
    for name in ("edge_refine_iterations", "track_refine_iterations"):
        v = tuple(getattr(config, name))
        if any((not isinstance(k, int)) or k < 0 for k in v):
            raise ConfigError(f"tracker.{name}: must be a list of integers >= 0 (coarse to fine; empty = keep the estimate), got {list(v)!r}")
    for name in ("track_scale", "keyframe_scale"):
        v = getattr(config, name)
        if v not in (1, 2, 4):
            raise ConfigError(f"tracker.{name}: must be 1, 2 or 4 (register every n-th pixel), got {v!r}")
    for name in ("loop_min_keyframe_gap", "loop_max_candidates", "local_edges", "loop_cooldown_keyframes", "loop_skip_linked", "pose_graph_min_keyframes",
                 "relocalise_candidates", "orb_features", "pnp_min_inliers"):
        v = getattr(config, name)
        if v < 0:
            raise ConfigError(f"tracker.{name}: must be >= 0, got {v!r}")


class Tracker(abc.ABC):
    """Per-frame pose estimation with keyframes; accepts refined poses fed back."""

    def __init__(self, config: TrackerConfig) -> None:
        _validate_config(config)
        self.config = config

    @abc.abstractmethod
    def track(self, frame: Frame) -> TrackResult:
        """Estimate the pose of the next frame (frames come in order, one at a time)."""

    @abc.abstractmethod
    def trajectory(self) -> dict[int, np.ndarray]:
        """Current best ``T_world_camera`` [4, 4] of every tracked frame, by frame index."""

    @abc.abstractmethod
    def apply_refined_poses(self, T_world_cameras: dict[int, np.ndarray]) -> None:
        """Replace the poses of already tracked frames (values [4, 4]); all or nothing."""

    @property
    @abc.abstractmethod
    def keyframe_indices(self) -> list[int]:
        """Frame indices of the keyframes, oldest first."""

    def finish(self) -> dict[int, np.ndarray]:
        """Complete work still pending at the end of a sequence (the open3d tracker's
        background edge search for its last keyframe, and the pose-graph solve it calls for)
        and return the keyframes it corrected (frame index -> ``T_world_camera`` [4, 4])."""
        return {}

    def _validate_refined(self, T_world_cameras: dict[int, np.ndarray], known: set[int]) -> dict[int, np.ndarray]:
        checked = {}
        for index, T in T_world_cameras.items():
            i = int(index)
            if i not in known:
                raise TrackingError(f"apply_refined_poses: frame {i} has not been tracked (tracked: {len(known)} frames)")
            checked[i] = _orthonormalise(_check_pose_input(i, T))
        return checked


# ---------------------------------------------------------------------------------------
# Ground-truth poses
# ---------------------------------------------------------------------------------------


class GroundTruthTracker(Tracker):
    """Uses ``frame.T_world_camera``; keyframes by the same motion thresholds as open3d."""

    def __init__(self, config: TrackerConfig) -> None:
        super().__init__(config)
        self._poses: dict[int, np.ndarray] = {}
        self._keyframes: list[int] = []
        self._last_good: np.ndarray | None = None

    def track(self, frame: Frame) -> TrackResult:
        t0 = time.perf_counter()
        i = int(frame.index)
        if i in self._poses:
            raise TrackingError(f"frame {i}: already tracked (frames must come in order, once each)")
        T = frame.T_world_camera
        fallback = self._last_good if self._last_good is not None else np.eye(4)
        if T is None or not is_rigid(T):
            why = "has no ground-truth pose" if T is None else "has a ground-truth pose that is not a rigid transform"
            self._poses[i] = fallback.copy()
            return TrackResult(
                fallback.copy(), False, f"frame {i}: {why}; kept the last good pose", False,
                timings={"total": time.perf_counter() - t0}, frame_index=i,
            )
        T = np.asarray(T, dtype=np.float64).copy()
        is_kf = not self._keyframes
        if not is_kf:
            kf = self._keyframes[-1]
            dt, dr = pose_change(self._poses[kf], T)
            is_kf = dt > self.config.keyframe_translation_m or dr > self.config.keyframe_rotation_deg or i - kf >= self.config.keyframe_max_gap
        self._poses[i] = T
        self._last_good = T
        if is_kf:
            self._keyframes.append(i)
        return TrackResult(T.copy(), True, f"frame {i}: ground-truth pose", is_kf, timings={"total": time.perf_counter() - t0}, frame_index=i, fitness=1.0)

    def trajectory(self) -> dict[int, np.ndarray]:
        return {i: T.copy() for i, T in self._poses.items()}

    def apply_refined_poses(self, T_world_cameras: dict[int, np.ndarray]) -> None:
        checked = self._validate_refined(T_world_cameras, set(self._poses))
        self._poses.update(checked)

    @property
    def keyframe_indices(self) -> list[int]:
        return list(self._keyframes)


# ---------------------------------------------------------------------------------------
# Open3D odometry + keyframes + loop closure + pose graph
# ---------------------------------------------------------------------------------------


_VIEW_CACHE_LOCK = threading.Lock()


@dataclass
class _View:
    """One frame as the tracker keeps it (the latest good frame and every keyframe).

    Only compact arrays are stored (~0.6 MB at 320x240); the Open3D images the odometry
    needs are built from them on use and cached only while the view is *hot* (the latest
    keyframe and the last good frame), so hundreds of keyframes stay cheap to hold.
    """

    rgb: np.ndarray  # [H, W, 3] uint8
    depth_np: np.ndarray  # [H, W] float32 metres, 0 = missing
    #: Fraction of pixels with usable depth (valid and within depth_max).
    usable: float
    gray: np.ndarray  # [H, W] uint8, for ORB features
    hybrid: bool  # the odometry reads colour (hybrid) or depth only
    #: ORB keypoints as camera-frame 3D points [M, 3] (NaN rows where depth is missing),
    #: pixel positions [M, 2] and descriptors [M, 32] uint8; computed on first use.
    orb: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    hot: bool = True
    _o3d: dict[int, tuple[Any, Any]] = field(default_factory=dict)  # by scale, while hot

    def o3d(self, scale: int = 1) -> tuple[Any, Any]:
        """(o3d.t.geometry.RGBDImage with Float32 colour and depth, the depth Image) of every
        ``scale``-th pixel in both directions (pixel (u, v) of the result is pixel
        (scale * u, scale * v) of the frame, so its K is K with fx, fy, cx, cy / scale)."""
        cached = self._o3d.get(scale)
        if cached is not None:
            return cached
        import open3d.core as o3c
        import open3d.t.geometry as o3tg

        d = self.depth_np if scale == 1 else np.ascontiguousarray(self.depth_np[::scale, ::scale])
        depth = o3tg.Image(o3c.Tensor(d))
        # Point-to-plane reads only the depth; the colour slot then holds the same image.
        color = depth
        if self.hybrid:
            rgb = self.rgb if scale == 1 else self.rgb[::scale, ::scale]
            color = o3tg.Image(o3c.Tensor(np.ascontiguousarray(rgb, dtype=np.float32) * np.float32(1.0 / 255.0)))
        out = (o3tg.RGBDImage(color, depth), depth)
        with _VIEW_CACHE_LOCK:  # the background edge search reads views too
            if self.hot:
                self._o3d[scale] = out
        return out

    @property
    def image(self) -> Any:
        return self.o3d()[0]

    @property
    def depth(self) -> Any:
        return self.o3d()[1]

    def cool(self) -> None:
        """No longer in every frame's use: drop the cached Open3D images."""
        with _VIEW_CACHE_LOCK:
            self.hot = False
            self._o3d = {}


@dataclass
class _Keyframe:
    frame_index: int
    T_world_camera: np.ndarray  # [4, 4]
    view: _View
    #: Inlier fraction of the first frame registered to this keyframe (the noise level).
    reference_fitness: float | None = None
    #: Length of the keyframe chain from the first keyframe to this one (metres).
    path_length: float = 0.0

    @property
    def image(self) -> Any:
        return self.view.image

    @property
    def depth(self) -> Any:
        return self.view.depth


@dataclass
class _Edge:
    source: int  # keyframe position (node id)
    target: int
    T_target_source: np.ndarray  # [4, 4]
    information: np.ndarray  # [6, 6]
    uncertain: bool


@dataclass
class _Record:
    keyframe: int  # keyframe position the frame is attached to
    T_keyframe_camera: np.ndarray  # [4, 4]
    ok: bool


@dataclass
class _Registration:
    T_target_source: np.ndarray  # [4, 4]
    fitness: float
    ok: bool
    why: str


#: One candidate of a keyframe's edge search: (keyframe position, its view, its
#: T_world_camera [4, 4], the keyframe path length to it in metres, whether it is a loop candidate).
_Candidate = tuple[int, "_View", np.ndarray, float, bool]
#: An accepted edge of that search: (candidate position, T_candidate_new [4, 4], information [6, 6], is a loop closure).
_Accepted = tuple[int, np.ndarray, np.ndarray, bool]


@dataclass
class _EdgeSearch:
    """A new keyframe's registrations to earlier keyframes: done, or running in the background."""

    keyframe: int  # position of the new keyframe
    frame_index: int
    #: ([accepted edges], seconds it took), the background thread's future of that, or
    #: None when there were no candidates.
    result: "Future | tuple[list[_Accepted], float] | None"


class Open3DTracker(Tracker):
    """Frame-to-keyframe RGB-D odometry with keyframe edges, loop closure and a pose graph."""

    def __init__(self, config: TrackerConfig) -> None:
        super().__init__(config)
        import open3d as o3d
        import open3d.core as o3c
        import open3d.t.pipelines.odometry as o3od
        from open3d.pipelines import registration as o3reg

        self._o3d, self._o3c, self._o3od, self._o3reg = o3d, o3c, o3od, o3reg
        o3d.utility.set_max_threads(int(config.num_threads))
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self._method = o3od.Method.PointToPlane if config.method == "point_to_plane" else o3od.Method.Hybrid
        self._params = o3od.OdometryLossParams(config.depth_outlier_trunc, config.depth_huber_delta, config.intensity_huber_delta)
        rel = float(config.convergence_relative_change)

        def criteria(iterations: tuple[int, ...]) -> list:
            return [o3od.OdometryConvergenceCriteria(int(k), rel, rel) for k in iterations]

        self._criteria = criteria(config.iterations)
        self._kf_criteria = criteria(config.keyframe_iterations)
        self._refine_criteria = criteria(config.edge_refine_iterations)
        self._track_refine_criteria = criteria(config.track_refine_iterations)
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new sequence)."""
        pending = getattr(self, "_pending", None)
        if pending is not None and isinstance(pending.result, Future):
            pending.result.exception()  # let a running search end before its views are dropped
        self._pending: _EdgeSearch | None = None
        self._keyframes: list[_Keyframe] = []
        self._edges: list[_Edge] = []
        self._records: dict[int, _Record] = {}
        self._K: np.ndarray | None = None
        self._size: tuple[int, int] | None = None
        self._last_good: int | None = None  # frame index
        self._last_view: _View | None = None  # the last good frame
        self._hot_views: list[_View] = []  # views whose Open3D images are cached
        self._lost_streak = 0  # frames lost in a row
        self._velocity = np.eye(4)  # T_prev_cur of the last good step
        self._velocity_valid = False
        self._loop_closures: list[tuple[int, int]] = []
        self._last_loop_keyframe = -(10**9)  # keyframe position of the last loop closure
        self._num_pose_graph_solves = 0
        if not hasattr(self, "_executor"):
            self._executor: ThreadPoolExecutor | None = None  # started on the first background search
            self._background = _use_background_search(self.config)

    # -- public -----------------------------------------------------------------------
    @property
    def keyframe_indices(self) -> list[int]:
        return [kf.frame_index for kf in self._keyframes]

    @property
    def loop_closures(self) -> list[tuple[int, int]]:
        """Every accepted loop closure so far, (new keyframe, old keyframe) frame indices."""
        return list(self._loop_closures)

    @property
    def num_pose_graph_solves(self) -> int:
        return self._num_pose_graph_solves

    def trajectory(self) -> dict[int, np.ndarray]:
        return {i: self._pose_of(i) for i in self._records}

    def apply_refined_poses(self, T_world_cameras: dict[int, np.ndarray]) -> None:
        checked = self._validate_refined(T_world_cameras, set(self._records))
        kf_pos = {kf.frame_index: p for p, kf in enumerate(self._keyframes)}
        # Keyframes first (their non-keyframes follow them), then the other frames.
        for i, T in checked.items():
            if i in kf_pos:
                self._keyframes[kf_pos[i]].T_world_camera = T
        for i, T in checked.items():
            if i not in kf_pos:
                rec = self._records[i]
                rec.T_keyframe_camera = np.linalg.inv(self._keyframes[rec.keyframe].T_world_camera) @ T

    def finish(self) -> dict[int, np.ndarray]:
        if self._pending is None:
            return {}
        before = {kf.frame_index: kf.T_world_camera for kf in self._keyframes}
        self._collect(self._last_good if self._last_good is not None else -1, {})
        return self._corrections_since(before)[0]

    def track(self, frame: Frame) -> TrackResult:
        t_start = time.perf_counter()
        timings: dict[str, float] = {}
        i = int(frame.index)
        if i in self._records:
            raise TrackingError(f"frame {i}: already tracked (frames must come in order, once each)")
        cfg = self.config
        if self._K is None:
            self._K = np.asarray(frame.K, dtype=np.float64)
            self._size = (frame.width, frame.height)
        elif (frame.width, frame.height) != self._size or not np.allclose(frame.K, self._K):
            raise TrackingError(
                f"frame {i}: resolution {frame.width}x{frame.height} / intrinsics differ from the first frame's "
                f"{self._size[0]}x{self._size[1]}; the tracker needs one camera per sequence"
            )

        depth = np.where(np.isfinite(frame.depth), frame.depth, 0.0).astype(np.float32)
        valid = (depth > 0) & (depth <= cfg.depth_max)
        frac = float(valid.mean())
        if frac < cfg.min_valid_depth_fraction:
            return self._lost(i, f"frame {i}: only {100 * frac:.1f}% of pixels have valid depth (need >= {100 * cfg.min_valid_depth_fraction:.1f}%)", timings, t_start)

        view = _View(rgb_to_uint8(frame.rgb), np.ascontiguousarray(depth), frac, _gray(frame.rgb), self.config.method == "hybrid")

        if not self._keyframes:
            T0 = np.eye(4)
            if cfg.anchor_first_to_gt and frame.T_world_camera is not None and is_rigid(frame.T_world_camera):
                T0 = _orthonormalise(np.asarray(frame.T_world_camera, dtype=np.float64))
            self._keyframes.append(_Keyframe(i, T0, view))
            self._records[i] = _Record(0, np.eye(4), True)
            self._lost_streak = 0  # frames lost before the first keyframe leave nothing to relocalise against
            self._set_last_good(i, view)
            timings["total"] = time.perf_counter() - t_start
            return TrackResult(T0.copy(), True, f"frame {i}: first frame, keyframe 0", True, timings=timings, frame_index=i, fitness=1.0)

        # Constant-velocity prediction from the last good frame, used relative to the keyframe.
        predicted_motion = self._velocity if self._velocity_valid else np.eye(4)
        t0 = time.perf_counter()
        kf_pos = len(self._keyframes) - 1
        kf = self._keyframes[kf_pos]
        reg = self._track(view, kf.view, np.linalg.inv(kf.T_world_camera) @ (self._pose_of(self._last_good) @ predicted_motion))
        messages: list[str] = []
        loops: list[tuple[int, int]] = []
        before = {kf.frame_index: kf.T_world_camera for kf in self._keyframes}
        # The previous keyframe's edge search (in the background during this odometry).
        msgs, lp = self._collect(i, timings)
        messages.extend(msgs)
        loops.extend(lp)
        # The search may have moved keyframes: from here on every pose is the current graph's, so
        # inline and background search see the same numbers (the odometry above used only
        # keyframe-relative ones).
        T_world_prev = self._pose_of(self._last_good)
        T_world_pred = T_world_prev @ predicted_motion
        promoted = recovered = False
        if not reg.ok and self._lost_streak == 0 and self._last_good != kf.frame_index:
            # Lost the keyframe: fall back to the previous frame and make it the keyframe.
            reg_prev = self._track(view, self._last_view, np.linalg.inv(T_world_prev) @ T_world_pred)
            if reg_prev.ok:
                messages.append(f"registration to keyframe {kf.frame_index} failed ({reg.why}); used frame {self._last_good}, now a keyframe")
                msgs, lp = self._add_keyframe(self._last_good, self._last_view, timings)
                messages.extend(msgs)
                loops.extend(lp)
                kf_pos = len(self._keyframes) - 1
                kf = self._keyframes[kf_pos]
                reg = reg_prev
                promoted = True
                T_world_prev = self._pose_of(self._last_good)
        if (not reg.ok or self._lost_streak > 0) and cfg.relocalise_candidates > 0:
            t1 = time.perf_counter()
            found = self._relocalise(i, view, T_world_prev, T_world_pred)
            timings["relocalise"] = time.perf_counter() - t1
            if found is not None:
                why = f"registration to keyframe {kf.frame_index} failed ({reg.why})" if not reg.ok else "the previous frame was lost"
                messages.append(f"{why}; relocalised against keyframe {self._keyframes[found[0]].frame_index} ({found[2]})")
                kf_pos, reg = found[0], found[1]
                kf = self._keyframes[kf_pos]
                recovered = True
            elif reg.ok:
                # After a loss the camera may be anywhere: a dense registration alone is not trusted.
                reg = _Registration(reg.T_target_source, reg.fitness, False,
                                    f"the previous frame was lost and relocalisation found no keyframe whose ORB matches confirm a pose "
                                    f"(dense registration fitness {reg.fitness:.2f} alone is not trusted)")
        timings["odometry"] = time.perf_counter() - t0
        if not reg.ok:
            return self._lost(i, f"frame {i}: odometry failed against keyframe {kf.frame_index}: {reg.why}", timings, t_start, T_world_pred)

        T_world_cur = kf.T_world_camera @ reg.T_target_source
        dt, dr = pose_change(T_world_prev, T_world_cur)
        gap = max(1, i - self._last_good)
        if dt > cfg.max_translation_per_frame_m * gap or dr > cfg.max_rotation_per_frame_deg * gap:
            return self._lost(
                i,
                f"frame {i}: implausible motion {100 * dt:.1f} cm / {dr:.1f} deg since frame {self._last_good} "
                f"(limit {100 * cfg.max_translation_per_frame_m:.0f} cm / {cfg.max_rotation_per_frame_deg:.0f} deg per frame)",
                timings, t_start, T_world_pred,
            )
        self._records[i] = _Record(kf_pos, reg.T_target_source, True)
        # The measured motion, before this frame's own keyframe search can correct either pose.
        velocity = np.linalg.inv(T_world_prev) @ T_world_cur if gap == 1 else None
        head = f"frame {i}: tracked against keyframe {kf.frame_index} (fitness {reg.fitness:.2f})"
        kdt, kdr = pose_change(kf.T_world_camera, T_world_cur)
        if kf.reference_fitness is None:
            kf.reference_fitness = reg.fitness
        make_kf = (
            recovered
            or kdt > cfg.keyframe_translation_m
            or kdr > cfg.keyframe_rotation_deg
            or i - kf.frame_index >= cfg.keyframe_max_gap
            or reg.fitness < cfg.keyframe_fitness_drop * kf.reference_fitness
        )
        if make_kf:
            msgs, lp = self._add_keyframe(i, view, timings)
            messages.extend(msgs)
            loops.extend(lp)
        corrections, sizes = self._corrections_since(before)
        self._set_last_good(i, view, velocity)
        self._lost_streak = 0
        T_out = self._pose_of(i)
        timings["total"] = time.perf_counter() - t_start
        if make_kf:
            head += f", new keyframe {len(self._keyframes) - 1}"
        if promoted:
            head += " after promoting the previous frame"
        if recovered:
            head += " after relocalisation"
        return TrackResult(
            T_out, True, "; ".join([head] + messages), make_kf, corrections, timings,
            frame_index=i, correction_sizes=sizes, loop_closures=loops, fitness=reg.fitness,
        )

    # -- internals --------------------------------------------------------------------
    def _pose_of(self, i: int) -> np.ndarray:
        rec = self._records[i]
        return self._keyframes[rec.keyframe].T_world_camera @ rec.T_keyframe_camera

    def _set_last_good(self, i: int, view: _View, velocity: np.ndarray | None = None) -> None:
        """Make frame ``i`` the last good one; ``velocity`` [4, 4] is T_prev_cur from the previous
        frame (None: no constant-velocity prediction for the next frame)."""
        self._velocity = np.eye(4) if velocity is None else velocity
        self._velocity_valid = velocity is not None
        self._last_good = i
        self._last_view = view
        # Only the last good frame and the latest keyframe keep their Open3D images.
        hot = [view, self._keyframes[-1].view]
        for old in self._hot_views:
            if all(old is not h for h in hot):
                old.cool()
        self._hot_views = hot

    def _lost(self, i: int, message: str, timings: dict, t_start: float, T_guess: np.ndarray | None = None) -> TrackResult:
        if T_guess is None:
            T_guess = self._pose_of(self._last_good) if self._last_good is not None else np.eye(4)
        if self._keyframes:
            kf_pos = len(self._keyframes) - 1
            self._records[i] = _Record(kf_pos, np.linalg.inv(self._keyframes[kf_pos].T_world_camera) @ T_guess, False)
        # A failed first frame has no keyframe to hang on and stays out of the trajectory.
        self._velocity_valid = False
        self._lost_streak += 1
        timings["total"] = time.perf_counter() - t_start
        return TrackResult(np.array(T_guess, dtype=np.float64), False, message + "; tracking lost, pose is a prediction", False, timings=timings, frame_index=i)

    def _register(self, source: _View, target: _View, T_init: np.ndarray, criteria: list, scale: int = 1) -> _Registration:
        """Register the source view onto the target view on every ``scale``-th pixel.

        T_init [4, 4] is T_target_source's initial guess (metres, so it does not depend on
        ``scale``); ``criteria`` holds one convergence criterion per pyramid level, coarse to fine.
        """
        o3c, o3od = self._o3c, self._o3od
        cfg = self.config
        if not np.isfinite(T_init).all():
            return _Registration(np.eye(4), 0.0, False, "non-finite initial guess")
        K = self._K
        if scale != 1:
            K = K.copy()
            K[:2] /= float(scale)
        try:
            res = o3od.rgbd_odometry_multi_scale(
                source.o3d(scale)[0], target.o3d(scale)[0], o3c.Tensor(K), o3c.Tensor(np.ascontiguousarray(T_init)),
                1.0, float(self.config.depth_max), criteria, self._method, self._params,
            )
        except RuntimeError as exc:  # Open3D raises when no correspondence is left
            return _Registration(np.eye(4), 0.0, False, f"Open3D odometry error: {str(exc).strip().splitlines()[-1]}")
        T = res.transformation.numpy().astype(np.float64)
        fitness = float(res.fitness)
        if not np.isfinite(T).all() or not is_rigid(T, tol=1e-2):
            return _Registration(np.eye(4), fitness, False, "non-finite or non-rigid transform")
        T = _orthonormalise(T)
        usable_fitness = fitness / max(source.usable, 1e-6)
        if fitness < cfg.min_fitness and (usable_fitness < cfg.min_usable_fitness or fitness < cfg.min_fitness_floor):
            return _Registration(
                T, fitness, False,
                f"inlier fraction {fitness:.3f} < {cfg.min_fitness} of all pixels, {usable_fitness:.3f} of usable pixels "
                f"(accepted from {cfg.min_usable_fitness} with at least {cfg.min_fitness_floor} of all)",
            )
        return _Registration(T, fitness, True, "")

    def _register_refined(self, source: _View, target: _View, T_init: np.ndarray, criteria: list, scale: int, refine: list) -> _Registration:
        """Registration at ``scale``; when that is subsampled and ``refine`` is not empty, the
        result is re-registered at full resolution with ``refine`` (which decides ``ok``)."""
        reg = self._register(source, target, T_init, criteria, scale)
        if reg.ok and scale > 1 and refine:
            reg = self._register(source, target, reg.T_target_source, refine)
        return reg

    def _track(self, source: _View, target: _View, T_init: np.ndarray) -> _Registration:
        """Frame tracking: registration at ``track_scale``, then the full-resolution refinement."""
        return self._register_refined(source, target, T_init, self._criteria, self.config.track_scale, self._track_refine_criteria)

    def _consistent_backwards(self, view: _View, cand: _View, T_cand_view: np.ndarray) -> bool:
        """Whether registering ``cand`` back onto ``view`` (from inv(T_cand_view) [4, 4]) lands on the same pose."""
        cfg = self.config
        if cfg.edge_max_fb_error_m <= 0 and cfg.edge_max_fb_error_deg <= 0:
            return True
        back = self._register(cand, view, np.linalg.inv(T_cand_view), self._kf_criteria, cfg.keyframe_scale)
        if not back.ok:
            return False
        dt, dr = pose_change(np.eye(4), back.T_target_source @ T_cand_view)
        return (cfg.edge_max_fb_error_m <= 0 or dt <= cfg.edge_max_fb_error_m) and (cfg.edge_max_fb_error_deg <= 0 or dr <= cfg.edge_max_fb_error_deg)

    def _information(self, source_depth: Any, target_depth: Any, T_target_source: np.ndarray) -> np.ndarray:
        o3c = self._o3c
        info = self._o3od.compute_odometry_information_matrix(
            source_depth, target_depth, o3c.Tensor(self._K), o3c.Tensor(np.ascontiguousarray(T_target_source)),
            float(self.config.depth_outlier_trunc), 1.0, float(self.config.depth_max),
        )
        return info.numpy().astype(np.float64)

    def _overlap(self, info: np.ndarray) -> float:
        w, h = self._size
        return float(info[5, 5]) / float(w * h)

    def _corrections_since(self, before: dict[int, np.ndarray]) -> tuple[dict[int, np.ndarray], dict[int, tuple[float, float]]]:
        """Keyframes (that existed in ``before``: frame index -> [4, 4]) moved since then."""
        cfg = self.config
        corrections, sizes = {}, {}
        for kf in self._keyframes:
            T_old = before.get(kf.frame_index)
            if T_old is None:
                continue
            dt, dr = pose_change(T_old, kf.T_world_camera)
            if dt > cfg.correction_report_m or dr > cfg.correction_report_deg:
                corrections[kf.frame_index] = kf.T_world_camera.copy()
                sizes[kf.frame_index] = (dt, dr)
        return corrections, sizes

    def _add_keyframe(self, i: int, view: _View, timings: dict) -> tuple[list[str], list[tuple[int, int]]]:
        cfg = self.config
        depth_img = view.depth
        t0 = time.perf_counter()
        rec = self._records[i]
        prev_pos = rec.keyframe
        prev = self._keyframes[prev_pos]
        T_prev_new = rec.T_keyframe_camera
        messages: list[str] = []
        # Odometry edge: the tracking estimate, optionally re-registered from it.
        reg = self._register(view, prev.view, T_prev_new, self._refine_criteria) if self._refine_criteria else None
        if reg is not None and reg.ok:
            ddt, ddr = pose_change(T_prev_new, reg.T_target_source)
            if ddt < cfg.loop_max_correction_m and ddr < cfg.loop_max_correction_deg:
                T_prev_new = reg.T_target_source
        info = self._information(depth_img, prev.depth, T_prev_new)
        new_pos = len(self._keyframes)
        T_world_new = prev.T_world_camera @ T_prev_new
        path = prev.path_length + float(np.linalg.norm(T_prev_new[:3, 3]))
        self._keyframes.append(_Keyframe(i, T_world_new, view, path_length=path))
        self._records[i] = _Record(new_pos, np.eye(4), True)
        self._edges.append(_Edge(new_pos, prev_pos, T_prev_new, info, False))
        timings["keyframe"] = timings.get("keyframe", 0.0) + time.perf_counter() - t0

        # The previous keyframe's search first: this one's candidates depend on its edges.
        msgs, loops = self._collect(i, timings)
        messages.extend(msgs)
        candidates = [
            (p, self._keyframes[p].view, self._keyframes[p].T_world_camera, self._keyframes[p].path_length, new_pos - p >= cfg.loop_min_keyframe_gap)
            for p in self._candidates(new_pos, prev_pos)
        ]
        if candidates and self._background:
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gs4-edge-search")
            result = self._executor.submit(self._search_edges, view, T_world_new, path, candidates)
            self._pending = _EdgeSearch(new_pos, i, result)
        else:
            self._pending = _EdgeSearch(new_pos, i, self._search_edges(view, T_world_new, path, candidates) if candidates else None)
            msgs, lp = self._collect(i, timings)
            messages.extend(msgs)
            loops.extend(lp)
        return messages, loops

    def _search_edges(self, view: _View, T_world_new: np.ndarray, path: float, candidates: list[_Candidate]) -> tuple[list[_Accepted], float]:
        """Register a new keyframe (its view, T_world_camera [4, 4], keyframe path length in
        metres) to candidate keyframes; the edges that pass every test, and the seconds taken.

        Runs in the background thread: it reads only its arguments and the tracker's fixed
        settings, and changes no tracker state.
        """
        t0 = time.perf_counter()
        cfg = self.config
        accepted: list[_Accepted] = []
        for cand_pos, cand_view, T_world_cand, cand_path, is_loop in candidates:
            T_init = np.linalg.inv(T_world_cand) @ T_world_new
            reg = self._register_refined(view, cand_view, T_init, self._kf_criteria, cfg.keyframe_scale, self._refine_criteria)
            if not reg.ok:
                continue
            ddt, ddr = pose_change(T_init, reg.T_target_source)
            travelled = path - cand_path
            if ddt > cfg.loop_max_correction_m + cfg.loop_correction_per_m * travelled:
                continue
            if ddr > cfg.loop_max_correction_deg + cfg.loop_correction_deg_per_m * travelled:
                continue
            cinfo = self._information(view.depth, cand_view.depth, reg.T_target_source)
            if self._overlap(cinfo) < cfg.edge_min_overlap:
                continue
            if is_loop and not self._consistent_backwards(view, cand_view, reg.T_target_source):
                continue
            accepted.append((cand_pos, reg.T_target_source, cinfo, is_loop))
        return accepted, time.perf_counter() - t0

    def _collect(self, i: int, timings: dict) -> tuple[list[str], list[tuple[int, int]]]:
        """Add the pending edge search's accepted edges to the pose graph (waiting for the
        background thread when it still runs) and solve the graph when that is due: after a
        loop closure, or after every keyframe beyond ``pose_graph_min_keyframes``. ``i`` is the
        frame being tracked (for messages). Returns messages and the loop closures added."""
        job = self._pending
        if job is None:
            return [], []
        self._pending = None
        cfg = self.config
        if isinstance(job.result, Future):
            t0 = time.perf_counter()
            accepted, seconds = job.result.result()
            timings["loop_closure_wait"] = timings.get("loop_closure_wait", 0.0) + time.perf_counter() - t0
            timings["loop_closure_background"] = timings.get("loop_closure_background", 0.0) + seconds
        elif job.result is not None:
            accepted, seconds = job.result
            timings["loop_closure"] = timings.get("loop_closure", 0.0) + seconds
        else:  # no candidates
            accepted = []
        loops = []
        for cand_pos, T, info, is_loop in accepted:
            self._edges.append(_Edge(job.keyframe, cand_pos, T, info, True))
            if is_loop:
                loops.append((job.frame_index, self._keyframes[cand_pos].frame_index))
        self._loop_closures.extend(loops)
        messages = []
        if loops:
            self._last_loop_keyframe = job.keyframe
            messages.append(f"keyframe of frame {job.frame_index}: loop closure with the keyframe(s) of frame(s) " + ", ".join(str(b) for _, b in loops))
        if loops or len(self._keyframes) > cfg.pose_graph_min_keyframes:
            t0 = time.perf_counter()
            messages.append(self._optimise_pose_graph(i))
            timings["pose_graph"] = timings.get("pose_graph", 0.0) + time.perf_counter() - t0
        return messages, loops

    # -- recovery -------------------------------------------------------------------------
    def _orb(self, view: _View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ORB features of a view: camera-frame points [M, 3] (NaN without depth), pixels [M, 2], descriptors [M, 32]."""
        if view.orb is None:
            import cv2

            orb = cv2.ORB_create(nfeatures=int(self.config.orb_features))
            kps, desc = orb.detectAndCompute(view.gray, None)
            if desc is None or not kps:
                view.orb = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 32), np.uint8))
                return view.orb
            uv = np.array([kp.pt for kp in kps], dtype=np.float64)  # [M, 2]
            H, W = view.depth_np.shape
            ui = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
            vi = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
            z = view.depth_np[vi, ui].astype(np.float64)
            z = np.where((z > 0) & (z <= self.config.depth_max), z, np.nan)
            K = self._K
            xyz = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], axis=1)
            view.orb = (xyz, uv, desc)
        return view.orb

    def _orb_matches(self, view: _View, kf: _Keyframe) -> tuple[np.ndarray, np.ndarray, int]:
        """Cross-checked ORB matches between a keyframe and a view: keyframe points [M, 3] (those
        with depth), view pixels [M, 2], and the number of matches with or without depth."""
        import cv2

        xyz_k, _, desc_k = self._orb(kf.view)
        _, uv_c, desc_c = self._orb(view)
        if len(desc_k) < 8 or len(desc_c) < 8:
            return np.zeros((0, 3)), np.zeros((0, 2)), 0
        matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(desc_k, desc_c)
        pairs = np.array([(m.queryIdx, m.trainIdx) for m in matches if np.isfinite(xyz_k[m.queryIdx, 2])], dtype=np.int64).reshape(-1, 2)
        return xyz_k[pairs[:, 0]], uv_c[pairs[:, 1]], len(matches)

    def _pnp_guess(self, xyz_k: np.ndarray, uv_c: np.ndarray) -> np.ndarray | None:
        """T_keyframe_camera [4, 4] from matched keyframe points [M, 3] / view pixels [M, 2] by PnP-RANSAC, or None."""
        import cv2

        if len(xyz_k) < self.config.pnp_min_inliers:
            return None
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            xyz_k.astype(np.float64), uv_c.astype(np.float64), self._K, None,
            iterationsCount=200, reprojectionError=float(self.config.pnp_reprojection_px), confidence=0.999, flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inliers is None or len(inliers) < self.config.pnp_min_inliers:
            return None
        R, _ = cv2.Rodrigues(rvec)
        T_cam_kf = np.eye(4)
        T_cam_kf[:3, :3] = R
        T_cam_kf[:3, 3] = tvec.ravel()
        return np.linalg.inv(T_cam_kf) if np.isfinite(T_cam_kf).all() else None

    def _reprojection_inliers(self, xyz_k: np.ndarray, uv_c: np.ndarray, T_kf_cam: np.ndarray) -> int:
        """How many matches (keyframe points [M, 3], view pixels [M, 2]) a pose T_keyframe_camera explains to pnp_reprojection_px."""
        if not len(xyz_k):
            return 0
        T = np.linalg.inv(T_kf_cam)
        p = xyz_k @ T[:3, :3].T + T[:3, 3]
        z = p[:, 2]
        front = z > 1e-3
        u = self._K[0, 0] * p[:, 0] / np.where(front, z, 1.0) + self._K[0, 2]
        v = self._K[1, 1] * p[:, 1] / np.where(front, z, 1.0) + self._K[1, 2]
        err = np.hypot(u - uv_c[:, 0], v - uv_c[:, 1])
        return int(np.sum(front & (err < self.config.pnp_reprojection_px)))

    def _relocalise_candidates(self, view: _View, T_world_prev: np.ndarray) -> tuple[list[int], dict[int, tuple]]:
        """Keyframe positions to try (the latest, the nearest to the last good pose, those with
        the most ORB matches) and the ORB matches computed for the ranking, by position."""
        cfg = self.config
        latest = len(self._keyframes) - 1
        near = sorted(range(latest), key=lambda p: (float(np.linalg.norm(self._keyframes[p].T_world_camera[:3, 3] - T_world_prev[:3, 3])), -p))
        matches: dict[int, tuple] = {}
        by_matches: list[int] = []
        if len(self._orb(view)[2]) >= 8:
            matches = {p: self._orb_matches(view, kf) for p, kf in enumerate(self._keyframes[:latest])}
            by_matches = sorted(matches, key=lambda p: (-matches[p][2], -p))
        out = [latest]
        for p in near[: cfg.relocalise_candidates] + by_matches[: cfg.relocalise_candidates]:
            if p not in out:
                out.append(p)
        return out, matches

    def _relocalise(self, i: int, view: _View, T_world_prev: np.ndarray, T_world_pred: np.ndarray) -> tuple[int, _Registration, str] | None:
        """Register a frame that normal tracking could not place; the best verified registration or None.

        Each candidate keyframe is registered from the pose prior and from an ORB +
        PnP-RANSAC guess with the keyframe iterations. A result must pass the inlier test
        and explain at least ``pnp_min_inliers`` ORB matches to ``pnp_reprojection_px``:
        in a room, walls and floor let dense registration converge to wrong poses with a
        fair inlier fraction (0.2-0.5 on ICL), so dense evidence alone is not trusted here.
        The result with the most explained matches wins.
        """
        cfg = self.config
        best = None
        candidates, ranked = self._relocalise_candidates(view, T_world_prev)
        for p in candidates:
            kf = self._keyframes[p]
            xyz_k, uv_c, _ = ranked[p] if p in ranked else self._orb_matches(view, kf)
            if len(xyz_k) < cfg.pnp_min_inliers:
                continue
            inits = [("pose prior", np.linalg.inv(kf.T_world_camera) @ T_world_pred)]
            guess = self._pnp_guess(xyz_k, uv_c)
            if guess is not None:
                inits.append(("ORB + PnP", guess))
            for how, T_init in inits:
                reg = self._register(view, kf.view, T_init, self._kf_criteria)
                if not reg.ok:
                    continue
                n = self._reprojection_inliers(xyz_k, uv_c, reg.T_target_source)
                if n < cfg.pnp_min_inliers:
                    continue
                if best is None or n > best[3]:
                    best = (p, reg, f"from the {how}, fitness {reg.fitness:.2f}, {n} of {len(xyz_k)} ORB matches explained", n)
        return None if best is None else best[:3]

    def _candidates(self, new_pos: int, prev_pos: int) -> list[int]:
        cfg = self.config
        new = self._keyframes[new_pos].T_world_camera
        local, loop = [], []
        for p, kf in enumerate(self._keyframes[:new_pos]):
            if p == prev_pos:
                continue
            d = float(np.linalg.norm(kf.T_world_camera[:3, 3] - new[:3, 3]))
            cos = float(np.clip(kf.T_world_camera[:3, 2] @ new[:3, 2], -1.0, 1.0))
            ang = math.degrees(math.acos(cos))
            if d > cfg.loop_search_radius_m or ang > cfg.loop_max_angle_deg:
                continue
            # Rank by a mix of distance and angle (1 m ~ 45 degrees).
            score = d / cfg.loop_search_radius_m + ang / cfg.loop_max_angle_deg
            (loop if new_pos - p >= cfg.loop_min_keyframe_gap else local).append((score, p))
        local.sort()
        loop.sort()
        n_loop = 0 if new_pos - self._last_loop_keyframe <= cfg.loop_cooldown_keyframes else cfg.loop_max_candidates
        loop = loop[:n_loop]
        if cfg.loop_skip_linked > 0 and loop:
            first_recent = new_pos - cfg.loop_skip_linked  # keyframes first_recent .. new_pos - 1
            linked = set()
            for e in self._edges:
                if first_recent <= e.source < new_pos:
                    linked.add(e.target)
                if first_recent <= e.target < new_pos:
                    linked.add(e.source)
            loop = [(score, p) for score, p in loop if p not in linked]
        return [p for _, p in local[: cfg.local_edges]] + [p for _, p in loop]

    def _optimise_pose_graph(self, i: int) -> str:
        """Solve the keyframe pose graph and apply it when it converged; returns a message."""
        cfg = self.config
        reg = self._o3reg
        graph = reg.PoseGraph()
        for kf in self._keyframes:
            graph.nodes.append(reg.PoseGraphNode(kf.T_world_camera))
        for e in self._edges:
            graph.edges.append(reg.PoseGraphEdge(e.source, e.target, e.T_target_source, e.information, uncertain=e.uncertain))
        criteria = reg.GlobalOptimizationConvergenceCriteria()
        criteria.max_iteration = int(cfg.pose_graph_max_iterations)
        option = reg.GlobalOptimizationOption(
            max_correspondence_distance=float(cfg.depth_outlier_trunc),
            edge_prune_threshold=float(cfg.pose_graph_edge_prune_threshold),
            preference_loop_closure=float(cfg.pose_graph_preference_loop_closure),
            reference_node=0,
        )
        try:
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(), criteria, option)
        except RuntimeError as exc:
            return f"frame {i}: pose graph optimisation failed ({exc}); kept the previous poses"
        return self._accept_pose_graph(i, [np.asarray(n.pose, dtype=np.float64) for n in graph.nodes])

    def _accept_pose_graph(self, i: int, solved: list[np.ndarray]) -> str:
        """Apply a solved pose graph (one [4, 4] per keyframe) if it converged, else keep the old poses."""
        cfg = self.config
        if len(solved) != len(self._keyframes):
            return f"frame {i}: pose graph returned {len(solved)} poses for {len(self._keyframes)} keyframes; kept the previous poses"
        for p, T in enumerate(solved):
            if not is_rigid(T, tol=1e-2):
                return f"frame {i}: pose graph did not converge (keyframe {self._keyframes[p].frame_index} got a non-finite or non-rigid pose); kept the previous poses"
            dt, _ = pose_change(self._keyframes[p].T_world_camera, T)
            if dt > cfg.pose_graph_max_correction_m:
                return (
                    f"frame {i}: pose graph did not converge (keyframe {self._keyframes[p].frame_index} would move "
                    f"{100 * dt:.1f} cm > {100 * cfg.pose_graph_max_correction_m:.0f} cm); kept the previous poses"
                )
        self._num_pose_graph_solves += 1
        moved = 0.0
        for kf, T in zip(self._keyframes, solved):
            T = _orthonormalise(T)
            moved = max(moved, pose_change(kf.T_world_camera, T)[0])
            kf.T_world_camera = T
        return f"pose graph over {len(self._keyframes)} keyframes / {len(self._edges)} edges (largest move {100 * moved:.2f} cm)"


def make_tracker(config: TrackerConfig) -> Tracker:
    """The tracker named by ``config.kind``."""
    if config.kind == "open3d":
        return Open3DTracker(config)
    if config.kind == "gt":
        return GroundTruthTracker(config)
    raise ConfigError(f"tracker.kind: unknown tracker {config.kind!r}, allowed values: 'open3d', 'gt'")

