"""Dense RGB-D registration of one view onto another (Open3D tensor odometry).

Open3D's convention, used throughout the tracker: registering source view s onto target
view t gives ``T_t_s`` with ``p_t = T_t_s @ p_s`` (metres, OpenCV camera axes).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from gs4.camera import is_rigid
from gs4.data.frame import resize_images, rgb_to_uint8
from gs4.slam.tracking.config import TrackerConfig
from gs4.slam.tracking.poses import orthonormalise, pose_change

__all__ = ["View", "Registration", "Registrar", "halvings", "shrink"]

#: Open3D's default relative change of inlier RMSE and fitness that ends a pyramid level.
_CONVERGENCE_RELATIVE_CHANGE = 1e-6

_VIEW_CACHE_LOCK = threading.Lock()


@dataclass
class View:
    """One frame as the tracker keeps it (the latest good frame and every keyframe).

    Only compact arrays are stored (~0.6 MB at 320x240); the Open3D images the odometry
    needs are built from them on use and cached only while the view is *hot* (the latest
    keyframe and the last good frame), so hundreds of keyframes stay cheap to hold.
    """

    frame_index: int
    rgb: np.ndarray  # [H, W, 3] uint8
    depth_np: np.ndarray  # [H, W] float32 metres, 0 = missing
    #: Fraction of pixels with usable depth (valid and within depth_max).
    usable: float
    gray: np.ndarray  # [H, W] uint8, for ORB features
    K: np.ndarray  # [3, 3] float64 pinhole intrinsics (pixel centres at integers)
    hybrid: bool  # the odometry reads colour (hybrid) or depth only
    #: ORB keypoints as camera-frame 3D points [M, 3] (NaN rows where depth is missing),
    #: pixel positions [M, 2] and descriptors [M, 32] uint8; computed on first use.
    orb: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    hot: bool = True
    _o3d: tuple[Any, Any] | None = field(default=None, repr=False)

    @classmethod
    def of(cls, index: int, rgb: np.ndarray, depth: np.ndarray, usable: float, K: np.ndarray, hybrid: bool, blur_sigma: float = 0.0) -> "View":
        """The view of frame ``index``: its colour [H, W, 3] float in [0, 1], its cleaned
        depth [H, W] float32 (0 = missing) and intrinsics K [3, 3]. The colour the odometry
        reads is Gaussian-smoothed by ``blur_sigma`` pixels (0: as given); the ORB features
        see the unsmoothed image."""
        assert rgb.shape[:2] == depth.shape and rgb.shape[2] == 3 and K.shape == (3, 3), (rgb.shape, depth.shape, K.shape)
        gray = _gray(rgb)
        if blur_sigma > 0:
            import cv2

            rgb = cv2.GaussianBlur(np.ascontiguousarray(rgb, dtype=np.float32), (0, 0), blur_sigma)
        return cls(int(index), rgb_to_uint8(rgb), np.ascontiguousarray(depth), usable, gray, K, hybrid)

    @property
    def num_pixels(self) -> int:
        return int(self.depth_np.size)

    def o3d(self) -> tuple[Any, Any]:
        """(o3d.t.geometry.RGBDImage with Float32 colour and depth, the depth Image)."""
        cached = self._o3d
        if cached is not None:
            return cached
        import open3d.core as o3c
        import open3d.t.geometry as o3tg

        depth = o3tg.Image(o3c.Tensor(self.depth_np))
        # Point-to-plane reads only the depth; the colour slot then holds the same image.
        color = depth
        if self.hybrid:
            color = o3tg.Image(o3c.Tensor(np.ascontiguousarray(self.rgb, dtype=np.float32) * np.float32(1.0 / 255.0)))
        out = (o3tg.RGBDImage(color, depth), depth)
        with _VIEW_CACHE_LOCK:  # the background edge search reads views too
            if self.hot:
                self._o3d = out
        return out

    def cool(self) -> None:
        """No longer in every frame's use: drop the cached Open3D images."""
        with _VIEW_CACHE_LOCK:
            self.hot = False
            self._o3d = None


@dataclass
class Registration:
    """The result of registering a source view onto a target view."""

    T_target_source: np.ndarray  # [4, 4]
    fitness: float  # fraction of source pixels that are inliers
    ok: bool  # passed the inlier test
    why: str  # the reason when not ok


class Registrar:
    """Open3D multi-scale RGB-D odometry with the tracker's residual, iterations and inlier test.

    Stateless apart from its settings, so the background edge search may share it.
    """

    def __init__(self, config: TrackerConfig) -> None:
        import open3d as o3d
        import open3d.core as o3c
        import open3d.t.pipelines.odometry as o3od

        self.config = config
        self._o3c, self._o3od = o3c, o3od
        o3d.utility.set_max_threads(int(config.num_threads))
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self._params = o3od.OdometryLossParams(config.depth_outlier_trunc, config.depth_huber_delta, config.intensity_huber_delta)
        method = {"point_to_plane": o3od.Method.PointToPlane, "hybrid": o3od.Method.Hybrid}

        def criteria(iterations: tuple[int, ...]) -> list:
            return [o3od.OdometryConvergenceCriteria(int(k), _CONVERGENCE_RELATIVE_CHANGE, _CONVERGENCE_RELATIVE_CHANGE) for k in iterations]

        #: levels -> [(Open3D method, convergence criteria per pyramid level)], run in turn.
        self._stages = {
            "frame": [(method[config.method], criteria(config.iterations))],
            "keyframe": [(method[config.method], criteria(config.keyframe_iterations))],
            "wide": [
                (method["point_to_plane"], criteria(config.keyframe_iterations)),
                (method[config.method], criteria(config.keyframe_refine_iterations)),
            ],
        }

    def register(self, source: View, target: View, T_init: np.ndarray, levels: Literal["frame", "keyframe", "wide"]) -> Registration:
        """Register ``source`` onto ``target`` from T_init [4, 4] (T_target_source's initial
        guess) with the tracker's residual (``method``) and the iterations of frame tracking
        (``iterations``) or of keyframe registrations (``keyframe_iterations``); ``wide``:
        point-to-plane first, which converges from centimetres and degrees farther than
        hybrid, then ``method`` from its result (``keyframe_refine_iterations``). The inlier
        test is the last stage's."""
        o3c, o3od = self._o3c, self._o3od
        cfg = self.config
        if not np.isfinite(T_init).all():
            return Registration(np.eye(4), 0.0, False, "non-finite initial guess")
        T = np.ascontiguousarray(T_init, dtype=np.float64)
        try:
            for method, criteria in self._stages[levels]:
                res = o3od.rgbd_odometry_multi_scale(
                    source.o3d()[0], target.o3d()[0], o3c.Tensor(source.K), o3c.Tensor(T),
                    1.0, float(cfg.depth_max), criteria, method, self._params,
                )
                T = np.ascontiguousarray(res.transformation.numpy(), dtype=np.float64)
        except RuntimeError as exc:  # Open3D raises when no correspondence is left
            return Registration(np.eye(4), 0.0, False, f"Open3D odometry error: {str(exc).strip().splitlines()[-1]}")
        fitness = float(res.fitness)
        if not np.isfinite(T).all() or not is_rigid(T, tol=1e-2):
            return Registration(np.eye(4), fitness, False, "non-finite or non-rigid transform")
        T = orthonormalise(T)
        usable_fitness = fitness / max(source.usable, 1e-6)
        if fitness < cfg.min_fitness and (usable_fitness < cfg.min_usable_fitness or fitness < cfg.min_fitness_floor):
            return Registration(
                T, fitness, False,
                f"inlier fraction {fitness:.3f} < {cfg.min_fitness} of all pixels, {usable_fitness:.3f} of usable pixels "
                f"(accepted from {cfg.min_usable_fitness} with at least {cfg.min_fitness_floor} of all)",
            )
        return Registration(T, fitness, True, "")

    def consistent_backwards(self, view: View, cand: View, T_cand_view: np.ndarray) -> bool:
        """Whether registering ``cand`` back onto ``view`` (from inv(T_cand_view) [4, 4]) lands
        on the same pose, within ``edge_max_fb_error_m`` / ``edge_max_fb_error_deg``."""
        cfg = self.config
        if cfg.edge_max_fb_error_m <= 0 and cfg.edge_max_fb_error_deg <= 0:
            return True
        back = self.register(cand, view, np.linalg.inv(T_cand_view), "keyframe")
        if not back.ok:
            return False
        dt, dr = pose_change(np.eye(4), back.T_target_source @ T_cand_view)
        return (cfg.edge_max_fb_error_m <= 0 or dt <= cfg.edge_max_fb_error_m) and (cfg.edge_max_fb_error_deg <= 0 or dr <= cfg.edge_max_fb_error_deg)

    def information(self, source: View, target: View, T_target_source: np.ndarray) -> np.ndarray:
        """Open3D's odometry information matrix [6, 6] of the pair at T_target_source [4, 4]."""
        o3c = self._o3c
        info = self._o3od.compute_odometry_information_matrix(
            source.o3d()[1], target.o3d()[1], o3c.Tensor(source.K), o3c.Tensor(np.ascontiguousarray(T_target_source)),
            float(self.config.depth_outlier_trunc), 1.0, float(self.config.depth_max),
        )
        return info.numpy().astype(np.float64)

    @staticmethod
    def overlap(source: View, information: np.ndarray) -> float:
        """Fraction of the source's pixels with a correspondence: info[5, 5] / (W * H)."""
        return float(information[5, 5]) / float(source.num_pixels)


def halvings(width: int, max_width: int) -> int:
    """How many times a frame ``width`` pixels wide is halved to be at most ``max_width``
    wide (0: ``max_width`` 0, no limit)."""
    n = 0
    while max_width > 0 and width > max_width:
        width = (width + 1) // 2
        n += 1
    return n


def shrink(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, times: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour [H, W, 3] float, depth [H, W] float32 metres (0 = missing) and K [3, 3] of a
    frame halved ``times`` times (odd sizes rounded up), resized as the datasets resize a
    frame (:func:`gs4.data.frame.resize_images`), so that a frame registered after halving is
    registered as the same frame read at the smaller size would be."""
    h, w = depth.shape
    sw, sh = w, h
    for _ in range(times):
        sw, sh = (sw + 1) // 2, (sh + 1) // 2
    if (sw, sh) == (w, h):
        return rgb, depth, K
    return resize_images(rgb, depth, K, sw, sh)


def _gray(rgb: np.ndarray) -> np.ndarray:
    """[H, W, 3] float RGB in [0, 1] -> [H, W] uint8 grey (ITU-R 601 weights, as OpenCV)."""
    g = rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114
    return (np.clip(g, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
