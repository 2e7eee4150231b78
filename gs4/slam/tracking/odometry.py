"""The ``open3d`` tracker: frame-to-keyframe RGB-D odometry on a keyframe graph.

Each frame is registered to the current keyframe (tensor RGB-D odometry, point-to-plane or
hybrid, multi-scale), from a constant-velocity guess. A frame becomes a keyframe when it
moved far enough from the keyframe (translation / rotation thresholds, a maximum frame gap)
or its overlap with it dropped; the :class:`~gs4.slam.tracking.keyframe_graph.KeyframeGraph`
then links it to earlier keyframes, closes loops and solves the pose graph. A frame that
does not register to the keyframe falls back to the previous frame (which becomes the
keyframe); one that registers to neither, and every frame after a lost one, goes to
:class:`~gs4.slam.tracking.relocalisation.Relocaliser`, and the relocalised frame becomes a
keyframe with an edge to the keyframe it was found against.

Failures are reported, never silently accepted: a frame with too little valid depth, a
failed or implausible registration give ``TrackResult.ok = False`` with the frame index in
the message; refined poses fed back through :meth:`Open3DTracker.apply_refined_poses` that
are not finite rigid transforms raise :class:`~gs4.errors.TrackingError` and change nothing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gs4.camera import is_rigid
from gs4.data.frame import Frame
from gs4.errors import TrackingError
from gs4.slam.tracking.config import TrackerConfig
from gs4.slam.tracking.interface import Corrections, Tracker, TrackResult
from gs4.slam.tracking.keyframe_graph import KeyframeGraph
from gs4.slam.tracking.poses import orthonormalise, pose_change
from gs4.slam.tracking.registration import Registrar, Registration, View, halvings, shrink
from gs4.slam.tracking.relocalisation import Relocaliser

__all__ = ["Open3DTracker"]


@dataclass
class _Attempt:
    """One frame's tracking while its steps run: the keyframe it is registered to and how."""

    index: int
    view: View
    kf_pos: int  # keyframe position the registration is against
    reg: Registration
    T_world_prev: np.ndarray  # [4, 4] the last good frame's pose in the current graph
    T_world_pred: np.ndarray  # [4, 4] the constant-velocity prediction
    messages: list[str]
    loops: list[tuple[int, int]]
    promoted: bool = False  # the previous frame became the keyframe
    recovered: bool = False  # found by relocalisation


class Open3DTracker(Tracker):
    """Frame-to-keyframe RGB-D odometry with keyframe edges, loop closure and a pose graph.

    ``registrar`` replaces the Open3D registration (for instance by a scripted one in tests).
    """

    def __init__(self, config: TrackerConfig, registrar: Registrar | None = None) -> None:
        super().__init__(config)
        self._registrar = registrar if registrar is not None else Registrar(config)
        self._graph = KeyframeGraph(config, self._registrar)
        self._relocaliser = Relocaliser(config, self._registrar)
        self._K: np.ndarray | None = None
        self._size: tuple[int, int] | None = None
        self._halvings = 0  # the frames are halved this often before registration (max_width)
        self._last_good: int | None = None  # frame index
        self._last_view: View | None = None  # the last good frame
        self._hot_views: list[View] = []  # views whose Open3D images are cached
        self._lost_streak = 0  # frames lost in a row
        self._velocity = np.eye(4)  # T_prev_cur of the last good step
        self._velocity_valid = False
        self._closed = False

    # -- public -----------------------------------------------------------------------
    @property
    def graph(self) -> KeyframeGraph:
        """The keyframe graph (read its views; the tracker changes it)."""
        return self._graph

    @property
    def keyframe_indices(self) -> list[int]:
        return self._graph.keyframe_indices

    def trajectory(self) -> dict[int, np.ndarray]:
        return self._graph.trajectory()

    def apply_refined_poses(self, T_world_cameras: dict[int, np.ndarray]) -> None:
        self._graph.set_refined(self._checked_refined(T_world_cameras, self._graph.tracked_frames))

    def finish(self) -> Corrections:
        if not self._graph.search_pending:
            return Corrections()
        self._graph.begin(None)
        self._graph.collect(self._last_good if self._last_good is not None else -1, {})
        return self._graph.end()

    def close(self) -> None:
        self._closed = True
        self._graph.close()

    def track(self, frame: Frame) -> TrackResult:
        t_start = time.perf_counter()
        timings: dict[str, float] = {}
        i = int(frame.index)
        self._check_frame(frame)
        cfg = self.config
        depth = np.where(np.isfinite(frame.depth), frame.depth, 0.0).astype(np.float32)
        frac = float(((depth > 0) & (depth <= cfg.depth_max)).mean())
        if frac < cfg.min_valid_depth_fraction:
            return self._lost(i, f"frame {i}: only {100 * frac:.1f}% of pixels have valid depth (need >= {100 * cfg.min_valid_depth_fraction:.1f}%)", timings, t_start)
        rgb, K = frame.rgb, self._K
        if self._halvings:
            rgb, depth, K = shrink(rgb, depth, K, self._halvings)
            frac = float(((depth > 0) & (depth <= cfg.depth_max)).mean())
        view = View.of(i, rgb, depth, frac, K, cfg.method == "hybrid", cfg.intensity_blur_sigma)
        if not len(self._graph):
            return self._first_frame(frame, view, timings, t_start)
        self._graph.begin(i)
        try:
            return self._track_next(view, timings, t_start)
        finally:
            self._graph.discard_changes()  # what a lost frame's call moved is not reported

    # -- the steps of one frame -----------------------------------------------------------
    def _check_frame(self, frame: Frame) -> None:
        """Frames come once each, in order, from one camera, to an open tracker."""
        i = int(frame.index)
        if self._closed:
            raise TrackingError(f"frame {i}: the tracker is closed")
        if self._graph.has_frame(i):
            raise TrackingError(f"frame {i}: already tracked (frames must come in order, once each)")
        if self._K is None:
            self._K = np.asarray(frame.K, dtype=np.float64)
            self._size = (frame.width, frame.height)
            self._halvings = halvings(frame.width, self.config.max_width)
        elif (frame.width, frame.height) != self._size or not np.allclose(frame.K, self._K):
            raise TrackingError(
                f"frame {i}: resolution {frame.width}x{frame.height} / intrinsics differ from the first frame's "
                f"{self._size[0]}x{self._size[1]}; the tracker needs one camera per sequence"
            )

    def _first_frame(self, frame: Frame, view: View, timings: dict, t_start: float) -> TrackResult:
        """The first usable frame is keyframe 0, at its ground-truth pose when it has one (``anchor_first_to_gt``)."""
        i = view.frame_index
        T0 = np.eye(4)
        if self.config.anchor_first_to_gt and frame.T_world_camera is not None and is_rigid(frame.T_world_camera):
            T0 = orthonormalise(np.asarray(frame.T_world_camera, dtype=np.float64))
        self._graph.start(i, T0, view)
        self._lost_streak = 0  # frames lost before the first keyframe leave nothing to relocalise against
        self._set_last_good(i, view)
        timings["total"] = time.perf_counter() - t_start
        return TrackResult(T0.copy(), True, f"frame {i}: first frame, keyframe 0", True, timings=timings, frame_index=i, fitness=1.0)

    def _track_next(self, view: View, timings: dict, t_start: float) -> TrackResult:
        cfg = self.config
        i = view.frame_index
        t0 = time.perf_counter()
        a = self._register_to_keyframe(view, timings)
        if not a.reg.ok and self._lost_streak == 0 and self._last_good != self._graph.node(a.kf_pos).frame_index:
            self._fall_back_to_previous_frame(a, timings)
        if (not a.reg.ok or self._lost_streak > 0) and cfg.relocalise_candidates > 0:
            self._relocalise(a, timings)
        timings["odometry"] = time.perf_counter() - t0
        kf = self._graph.node(a.kf_pos)
        if not a.reg.ok:
            return self._lost(i, f"frame {i}: odometry failed against keyframe {kf.frame_index}: {a.reg.why}", timings, t_start, a.T_world_pred)
        T_world_cur = kf.T_world_camera @ a.reg.T_target_source
        dt, dr = pose_change(a.T_world_prev, T_world_cur)
        gap = max(1, i - self._last_good)
        if dt > cfg.max_translation_per_frame_m * gap or dr > cfg.max_rotation_per_frame_deg * gap:
            return self._lost(
                i,
                f"frame {i}: implausible motion {100 * dt:.1f} cm / {dr:.1f} deg since frame {self._last_good} "
                f"(limit {100 * cfg.max_translation_per_frame_m:.0f} cm / {cfg.max_rotation_per_frame_deg:.0f} deg per frame)",
                timings, t_start, a.T_world_pred,
            )
        return self._accept(a, T_world_cur, gap, timings, t_start)

    def _register_to_keyframe(self, view: View, timings: dict) -> _Attempt:
        """Odometry against the latest keyframe from the constant-velocity guess, then the
        previous keyframe's edge search collected (it ran in the background meanwhile)."""
        graph = self._graph
        predicted_motion = self._velocity if self._velocity_valid else np.eye(4)
        kf_pos = len(graph) - 1
        kf = graph.node(kf_pos)
        # Keyframe-relative, so the result does not depend on what the search below moves.
        reg = self._registrar.register(view, kf.view, np.linalg.inv(kf.T_world_camera) @ (graph.pose_of(self._last_good) @ predicted_motion), "frame")
        messages, loops = graph.collect(view.frame_index, timings)
        # From here on every pose is the current graph's, so inline and background search see the same numbers.
        T_world_prev = graph.pose_of(self._last_good)
        return _Attempt(view.frame_index, view, kf_pos, reg, T_world_prev, T_world_prev @ predicted_motion, messages, loops)

    def _fall_back_to_previous_frame(self, a: _Attempt, timings: dict) -> None:
        """Lost the keyframe: register to the previous frame instead and make that the keyframe."""
        reg_prev = self._registrar.register(a.view, self._last_view, np.linalg.inv(a.T_world_prev) @ a.T_world_pred, "frame")
        if not reg_prev.ok:
            return
        kf = self._graph.node(a.kf_pos)
        a.messages.append(f"registration to keyframe {kf.frame_index} failed ({a.reg.why}); used frame {self._last_good}, now a keyframe")
        msgs, lp = self._graph.add_keyframe(self._last_good, self._last_view, timings)
        a.messages.extend(msgs)
        a.loops.extend(lp)
        a.kf_pos = len(self._graph) - 1
        a.reg = reg_prev
        a.promoted = True
        a.T_world_prev = self._graph.pose_of(self._last_good)

    def _relocalise(self, a: _Attempt, timings: dict) -> None:
        """Relocalise a frame that did not register, or that follows a lost one."""
        t1 = time.perf_counter()
        found = self._relocaliser.relocalise(a.view, self._graph, a.T_world_prev, a.T_world_pred)
        timings["relocalise"] = time.perf_counter() - t1
        if found is not None:
            kf = self._graph.node(a.kf_pos)
            why = f"registration to keyframe {kf.frame_index} failed ({a.reg.why})" if not a.reg.ok else "the previous frame was lost"
            a.messages.append(f"{why}; relocalised against keyframe {self._graph.node(found[0]).frame_index} ({found[2]})")
            a.kf_pos, a.reg = found[0], found[1]
            a.recovered = True
        elif a.reg.ok:
            # After a loss the camera may be anywhere: a dense registration alone is not trusted.
            a.reg = Registration(a.reg.T_target_source, a.reg.fitness, False,
                                 f"the previous frame was lost and relocalisation found no keyframe whose ORB matches confirm a pose "
                                 f"(dense registration fitness {a.reg.fitness:.2f} alone is not trusted)")

    def _needs_keyframe(self, a: _Attempt, T_world_cur: np.ndarray) -> bool:
        """A relocalised frame, or one that moved / aged / lost overlap enough relative to its keyframe."""
        cfg = self.config
        kf = self._graph.node(a.kf_pos)
        kdt, kdr = pose_change(kf.T_world_camera, T_world_cur)
        reference = self._graph.reference_fitness(a.kf_pos, a.reg.fitness)
        return (
            a.recovered
            or kdt > cfg.keyframe_translation_m
            or kdr > cfg.keyframe_rotation_deg
            or a.index - kf.frame_index >= cfg.keyframe_max_gap
            or a.reg.fitness < cfg.keyframe_fitness_drop * reference
        )

    def _accept(self, a: _Attempt, T_world_cur: np.ndarray, gap: int, timings: dict, t_start: float) -> TrackResult:
        """Attach the tracked frame to its keyframe, make it a keyframe when due, and report."""
        i = a.index
        graph = self._graph
        graph.attach(i, a.kf_pos, a.reg.T_target_source)
        # The measured motion, before this frame's own keyframe search can correct either pose.
        velocity = np.linalg.inv(a.T_world_prev) @ T_world_cur if gap == 1 else None
        head = f"frame {i}: tracked against keyframe {graph.node(a.kf_pos).frame_index} (fitness {a.reg.fitness:.2f})"
        make_kf = self._needs_keyframe(a, T_world_cur)
        if make_kf:
            msgs, lp = graph.add_keyframe(i, a.view, timings)
            a.messages.extend(msgs)
            a.loops.extend(lp)
        done = graph.end()
        self._set_last_good(i, a.view, velocity)
        self._lost_streak = 0
        T_out = graph.pose_of(i)
        timings["total"] = time.perf_counter() - t_start
        if make_kf:
            head += f", new keyframe {len(graph) - 1}"
        if a.promoted:
            head += " after promoting the previous frame"
        if a.recovered:
            head += " after relocalisation"
        return TrackResult(
            T_out, True, "; ".join([head] + a.messages), make_kf, done.corrections, timings, frame_index=i,
            correction_sizes=done.correction_sizes, loop_closures=a.loops, fitness=a.reg.fitness, pose_updates=done.pose_updates,
        )

    def _set_last_good(self, i: int, view: View, velocity: np.ndarray | None = None) -> None:
        """Make frame ``i`` the last good one; ``velocity`` [4, 4] is T_prev_cur from the previous
        frame (None: no constant-velocity prediction for the next frame)."""
        self._velocity = np.eye(4) if velocity is None else velocity
        self._velocity_valid = velocity is not None
        self._last_good = i
        self._last_view = view
        # Only the last good frame and the latest keyframe keep their Open3D images.
        hot = [view, self._graph.node(-1).view]
        for old in self._hot_views:
            if all(old is not h for h in hot):
                old.cool()
        self._hot_views = hot

    def _lost(self, i: int, message: str, timings: dict, t_start: float, T_guess: np.ndarray | None = None) -> TrackResult:
        """Report frame ``i`` lost; it hangs on the latest keyframe at T_guess [4, 4] (default: the last good pose)."""
        graph = self._graph
        if T_guess is None:
            T_guess = graph.pose_of(self._last_good) if self._last_good is not None else np.eye(4)
        if len(graph):
            kf_pos = len(graph) - 1
            graph.attach(i, kf_pos, np.linalg.inv(graph.node(kf_pos).T_world_camera) @ T_guess)
        # A failed first frame has no keyframe to hang on and stays out of the trajectory.
        self._velocity_valid = False
        self._lost_streak += 1
        timings["total"] = time.perf_counter() - t_start
        return TrackResult(np.array(T_guess, dtype=np.float64), False, message + "; tracking lost, pose is a prediction", False, timings=timings, frame_index=i)
