"""The tracker's settings (``tracker:`` in the system config), validated when built."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal

from gs4.errors import ConfigError

__all__ = ["TrackerConfig"]


@dataclass
class TrackerConfig:
    """Settings of the tracker. Every value is checked on construction; a bad one raises
    :class:`~gs4.errors.ConfigError` naming ``tracker.<key>``."""

    #: ``open3d``: RGB-D odometry + keyframes + loop closure; ``gt``: the dataset's poses.
    kind: Literal["open3d", "gt"] = "open3d"
    #: Odometry residual: hybrid (depth + intensity) or point-to-plane (depth only, faster).
    #: Point-to-plane slides along planar, noisy surfaces (walls, floors), where the
    #: intensity term of hybrid holds the camera.
    method: Literal["point_to_plane", "hybrid"] = "hybrid"
    #: Frames wider than this (pixels) are halved until they are not before they are
    #: registered (and kept as keyframes): the full-size level of a 640x480 frame holds
    #: three times the pixels of all coarser levels together. 0: register at the frame's
    #: own resolution.
    max_width: int = 320
    #: Iterations per pyramid level, coarse to fine, for frame-to-keyframe tracking.
    iterations: tuple[int, ...] = (10, 5, 3)
    #: Iterations per level (coarse to fine) for registrations to earlier keyframes
    #: (nearby and loop-closure candidates, whose initial guess carries the drift).
    keyframe_iterations: tuple[int, ...] = (20, 10, 5)
    #: A candidate edge whose registration fails a test below is registered once more from
    #: the same guess, point-to-plane first and then refined with ``method`` (this many
    #: iterations per level): the guess carries the drift gathered since the candidate
    #: keyframe, and point-to-plane converges from farther than hybrid, whose intensity term
    #: then holds the camera where planar surfaces let point-to-plane slide. Off when
    #: ``method`` is point-to-plane itself (nothing wider to try).
    edge_wide_retry: bool = True
    keyframe_refine_iterations: tuple[int, ...] = (5, 5, 5)
    #: Depth beyond this (metres) is ignored by the odometry (Kinect-like sensors reach
    #: 4-6 m; a shorter limit loses views that face a far wall).
    depth_max: float = 6.0
    #: Correspondences farther apart than this (metres) are outliers.
    depth_outlier_trunc: float = 0.07
    #: Gaussian smoothing (sigma, pixels of the registered image) of the colour the hybrid
    #: odometry reads: a wider basin for its intensity term, which otherwise follows sensor
    #: noise, blur and the aliasing of a resized image. 0: none.
    intensity_blur_sigma: float = 0.5
    depth_huber_delta: float = 0.05
    intensity_huber_delta: float = 0.1
    #: A frame needs at least this fraction of pixels with valid depth to be tracked.
    min_valid_depth_fraction: float = 0.05
    #: Registration accepted when at least this fraction of source pixels are inliers ...
    min_fitness: float = 0.15
    #: ... or when at least this fraction of the source's *usable* pixels (valid depth
    #: within ``depth_max``) are inliers and at least ``min_fitness_floor`` of all pixels
    #: are: facing a far wall, most depth lies beyond ``depth_max`` and the inlier fraction
    #: of all pixels stays low however well the rest registers.
    min_usable_fitness: float = 0.35
    min_fitness_floor: float = 0.05
    #: Largest plausible motion between consecutive frames (hand-held at 30 fps moves a few
    #: centimetres and degrees per frame; beyond these a registration failed).
    max_translation_per_frame_m: float = 0.25
    max_rotation_per_frame_deg: float = 30.0
    #: A frame becomes a keyframe when it moved this far from the keyframe ...
    keyframe_translation_m: float = 0.1
    keyframe_rotation_deg: float = 10.0
    #: ... or this many frames passed (a fifth of a second at 30 fps: every keyframe is also
    #: a view the mapper predicts from and the optimisation renders, and what enters the
    #: view between keyframes stays unmapped until the next one) ...
    keyframe_max_gap: int = 6
    #: ... or its inlier fraction against the keyframe fell below this fraction of the
    #: first frame's inlier fraction against it (relative, because the absolute value
    #: mostly measures the sensor's depth noise).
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
    #: Drop a loop candidate that already has an edge to one of the new keyframe's last
    #: ``loop_skip_linked`` predecessor keyframes: their odometry chain already ties the new
    #: keyframe to it, and a camera lingering near old keyframes would otherwise re-register
    #: the same pairs at every keyframe. Dropped candidates are not replaced; 0 turns it off.
    loop_skip_linked: int = 3
    #: Where each new keyframe's registrations to earlier keyframes run. ``background``: in
    #: a thread, so that they overlap the next frame's odometry (and, in the SLAM system,
    #: the frame's prediction and mapping); the next ``track`` call waits for them after its
    #: own odometry and then adds their edges, so the result does not depend on timing (the
    #: edges of ``inline`` search, entering the graph one frame later; ``finish`` adds the
    #: last keyframe's). ``inline``: inside the keyframe's ``track`` call. ``auto``:
    #: ``background`` when the process may use at least 2 cores (on one nothing overlaps).
    edge_search: Literal["auto", "background", "inline"] = "auto"
    #: An edge is kept when info[5, 5] / (W * H) (fraction of pixels with a correspondence)
    #: exceeds this.
    edge_min_overlap: float = 0.3
    #: A candidate edge may differ from the current estimate by at most the drift the
    #: tracker can have gathered between the two keyframes: this floor plus the per-metre
    #: rate times the path length between them (odometry drifts by a small fraction of the
    #: distance travelled; a registration that moves the estimate farther converged wrongly).
    loop_max_correction_m: float = 0.03
    loop_max_correction_deg: float = 1.0
    loop_correction_per_m: float = 0.03
    loop_correction_deg_per_m: float = 1.0
    #: ... plus these per degree the camera turned between them (drift also grows with
    #: rotation: a camera turning in place gathers it with almost no path length).
    loop_correction_m_per_deg: float = 0.003
    loop_correction_deg_per_deg: float = 0.1
    #: Forward-backward check of every candidate edge: the old keyframe is registered back
    #: onto the new one, starting from the inverse of the forward result, and the edge is
    #: dropped when the two disagree by more than either bound (a wrong local minimum of the
    #: dense odometry, such as a slide along a wall, is rarely the same from both sides; 0
    #: and 0 switch the check off).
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
    #: Keyframes relocalisation tries besides the latest: this many nearest the last good
    #: pose and this many with the most ORB matches (``gs4.slam.tracking.relocalisation``).
    #: 0 turns relocalisation off.
    relocalise_candidates: int = 3
    #: ORB features per image, the matches a relocalisation must explain and the
    #: reprojection error (pixels) that counts as explained.
    orb_features: int = 800
    pnp_min_inliers: int = 25
    pnp_reprojection_px: float = 3.0
    #: Open3D (TBB) worker threads.
    num_threads: int = 2

    def __post_init__(self) -> None:
        positive = (
            "depth_max", "depth_outlier_trunc", "depth_huber_delta", "intensity_huber_delta", "max_translation_per_frame_m",
            "max_rotation_per_frame_deg", "keyframe_translation_m", "keyframe_rotation_deg", "keyframe_max_gap",
            "loop_search_radius_m", "loop_max_angle_deg", "loop_max_correction_m", "loop_max_correction_deg",
            "loop_correction_per_m", "loop_correction_deg_per_m", "loop_correction_m_per_deg", "loop_correction_deg_per_deg", "pose_graph_max_iterations", "pose_graph_max_correction_m",
            "pnp_reprojection_px", "num_threads",
        )
        for name in positive:
            v = getattr(self, name)
            if not v > 0:
                raise ConfigError(f"tracker.{name}: must be positive, got {v!r}")
        if not self.intensity_blur_sigma >= 0:
            raise ConfigError(f"tracker.intensity_blur_sigma: must be >= 0 (0 = no smoothing), got {self.intensity_blur_sigma!r}")
        for name in ("edge_max_fb_error_m", "edge_max_fb_error_deg"):
            v = getattr(self, name)
            if not v >= 0:
                raise ConfigError(f"tracker.{name}: must be >= 0 (0 = no forward-backward check), got {v!r}")
        for name in ("min_valid_depth_fraction", "min_fitness", "min_usable_fitness", "min_fitness_floor", "keyframe_fitness_drop", "edge_min_overlap"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"tracker.{name}: must lie in [0, 1], got {v!r}")
        for name in ("iterations", "keyframe_iterations", "keyframe_refine_iterations"):
            v = tuple(getattr(self, name))
            if not v or any((not isinstance(k, int)) or k <= 0 for k in v):
                raise ConfigError(f"tracker.{name}: must be a non-empty list of positive integers (coarse to fine), got {list(v)!r}")
        for name in ("loop_min_keyframe_gap", "loop_max_candidates", "local_edges", "loop_skip_linked", "pose_graph_min_keyframes",
                     "relocalise_candidates", "orb_features", "pnp_min_inliers", "max_width"):
            v = getattr(self, name)
            if v < 0:
                raise ConfigError(f"tracker.{name}: must be >= 0, got {v!r}")

    @property
    def background_edge_search(self) -> bool:
        """Whether the edge search runs in a thread (``edge_search``; ``auto``: when the process may use 2 cores or more)."""
        if self.edge_search != "auto":
            return self.edge_search == "background"
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not Linux
            cores = os.cpu_count() or 1
        return cores >= 2
