"""The GS4 SLAM system: one :meth:`SLAMSystem.step` per RGB-D frame.

    frame -> tracker (T_world_camera) -> predictor (new Gaussians at the current stage)
          -> mapper (covisibility insertion, refinement, pruning)
          -> few-iteration joint Gaussian-pose optimisation (after pose corrections /
             new keyframes / on demand) -> poses fed back to the tracker

The system owns the map; callers (:class:`gs4.slam.runner.SequenceRunner`, which drives
it for ``gs4 run`` and the viewer's worker thread) read it through :meth:`snapshot` and
:meth:`render_view`, which return numpy copies.
"""

from __future__ import annotations

import importlib
import time
from concurrent.futures import ThreadPoolExecutor, wait
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np
import torch

from gs4.camera import invert_se3, quat_to_rotmat
from gs4.data.frame import Frame, rgb_to_uint8
from gs4.errors import GS4Error, TrackingError
from gs4.gaussians import GaussianMap, Gaussians
from gs4.render import rasterize
from gs4.slam.baseline import BaselineMapper
from gs4.slam.config import SystemConfig, check_stage
from gs4.slam.exposure import IDENTITY, apply_exposure, check_exposure, exposure_at, relative_exposure
from gs4.slam.mapper import Mapper
from gs4.slam.tracking import PoseUpdate, make_tracker, pose_change
from gs4.slam.tracking.poses import view_distance

__all__ = ["SLAMSystem", "StepResult", "OptimiseReport", "MapSnapshot", "RenderedView", "KeptFrame", "rows_of_frames", "follow_pose_updates"]
#: Gaussians follow a pose correction larger than this (metres or degrees).
_FOLLOW_MIN_M, _FOLLOW_MIN_DEG = 1e-5, 1e-3


def follow_pose_updates(gaussian_map: GaussianMap, updates: tuple[PoseUpdate, ...]) -> np.ndarray:
    """Move every Gaussian with the correction the tracker applied to the frame that created
    it (``TrackResult.pose_updates``). Returns the frames that moved by more than 1e-5 m or
    1e-3 degrees [T] int64 (none when no Gaussian moved)."""
    from gs4.slam.optimiser import apply_pose_corrections

    T_after: dict[int, np.ndarray] = {}
    for u in updates:
        dt, dr = pose_change(np.eye(4), u.T_delta)
        if dt > _FOLLOW_MIN_M or dr > _FOLLOW_MIN_DEG:
            T_after.update(dict.fromkeys(u.frames.tolist(), u.T_delta))
    T_before = dict.fromkeys(T_after, np.eye(4))
    if not apply_pose_corrections(gaussian_map, T_before, T_after, _FOLLOW_MIN_M, _FOLLOW_MIN_DEG):
        return np.zeros(0, np.int64)
    return np.asarray(sorted(T_after), np.int64)


def camera_to_world(g: Gaussians, T_world_camera: np.ndarray) -> Gaussians:
    """Gaussians given in a camera's frame moved rigidly into the world: mu <- R mu + t,
    q <- q_R * q (wxyz). T_world_camera [4, 4]; the rest of each Gaussian stays."""
    from gs4.camera import quat_multiply, rotmat_to_quat

    assert np.shape(T_world_camera) == (4, 4), np.shape(T_world_camera)
    T = torch.as_tensor(np.asarray(T_world_camera), dtype=g.means.dtype, device=g.means.device)
    q_R = rotmat_to_quat(T[:3, :3])[None].expand_as(g.quats)
    return replace(g, means=g.means @ T[:3, :3].T + T[:3, 3], quats=quat_multiply(q_R, g.quats))


@dataclass
class StepResult:
    """What one :meth:`SLAMSystem.step` did."""

    frame_index: int
    T_world_camera: np.ndarray  # [4, 4] the frame's estimated pose
    tracking_ok: bool
    tracker_message: str
    is_keyframe: bool
    corrected_frames: list[int]  # keyframes moved by loop closure / pose graph / optimisation
    touched_frame_ids: np.ndarray  # [T] int64 creating-frame ids of Gaussians added / changed / removed
    num_gaussians: int
    added: int = 0
    pruned: int = 0
    optimised_iterations: int = 0
    #: Seconds of tracking, prediction, mapping, optimisation, evaluation; they add up to the
    #: step's time (with ``predict_on: every_frame`` the prediction runs while the tracker
    #: works, and counts what it took beyond).
    timings: dict[str, float] = field(default_factory=dict)
    eval: dict | None = None  # live evaluation on every eval.every-th frame
    tracking_fitness: float | None = None  # the tracker's inlier fraction for the frame


@dataclass
class OptimiseReport:
    iterations: int
    frames: list[int]
    losses: list[float]
    seconds: float
    touched_frame_ids: np.ndarray  # [T] int64


@dataclass
class MapSnapshot:
    """Numpy copies of the map for viewers and export (N Gaussians)."""

    means: np.ndarray  # [N, 3] float32
    covariances: np.ndarray  # [N, 3, 3] float32
    rgb: np.ndarray  # [N, 3] float32 in [0, 1]
    opacities: np.ndarray  # [N] float32
    labels: np.ndarray  # [N] int64 argmax class
    label_conf: np.ndarray  # [N] float32 softmax max
    frame_id: np.ndarray  # [N] int64
    refine_count: np.ndarray  # [N] int64
    version: int
    #: [N] bool: centres from a depth measurement (``Gaussians.measured``); None = all.
    measured: np.ndarray | None = None


@dataclass
class RenderedView:
    rgb: np.ndarray  # [H, W, 3] float32
    depth: np.ndarray  # [H, W] float32 metres (0 where nothing was rendered)
    semantic: np.ndarray  # [H, W] int64 argmax class (UNLABELLED where alpha is low)
    alpha: np.ndarray  # [H, W] float32


@dataclass
class KeptFrame:
    """A keyframe as the optimisation needs it, kept compact for long runs.

    rgb [H, W, 3] uint8 (the optimisation renders without semantics, so no labels);
    depth [H, W] float32 metres. ``frame()`` gives it back as a :class:`Frame` (float RGB
    quantised to 8 bits, as the RGB of real sensors already is).
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray | None
    index: int
    timestamp: float

    @classmethod
    def of(cls, frame: Frame) -> "KeptFrame":
        return cls(rgb_to_uint8(frame.rgb), frame.depth, frame.K, frame.T_world_camera, frame.index, frame.timestamp)

    def frame(self) -> Frame:
        return Frame(self.rgb.astype(np.float32) * np.float32(1.0 / 255.0), self.depth, self.K, self.T_world_camera,
                     None, index=self.index, timestamp=self.timestamp)


def rows_of_frames(frame_id: torch.Tensor, ids: np.ndarray) -> torch.Tensor:
    """Row indices [M] of the Gaussians created by frames ``ids`` [T]. frame_id: [N] int64.

    The map appends frame by frame and compacts in order, so frame_id is normally
    non-decreasing and the rows are found by binary search; otherwise by a set test.
    """
    ids_t = torch.as_tensor(np.unique(ids), device=frame_id.device)
    if frame_id.numel() < 2 or bool((frame_id[1:] >= frame_id[:-1]).all()):
        lo = torch.searchsorted(frame_id, ids_t, side="left")
        hi = torch.searchsorted(frame_id, ids_t, side="right")
        spans = [torch.arange(int(a), int(b), device=frame_id.device) for a, b in zip(lo.tolist(), hi.tolist()) if b > a]
        return torch.cat(spans) if spans else torch.zeros(0, dtype=torch.int64, device=frame_id.device)
    return torch.nonzero(torch.isin(frame_id, ids_t), as_tuple=False)[:, 0]


#: Older keyframes, nearest in pose, that a frame's exposure is measured against besides the latest.
EXPOSURE_OLD_REFERENCES = 2


class SLAMSystem:
    """GS4 (or the per-scene baseline) over a stream of frames of one camera."""

    def __init__(self, config: SystemConfig, *, K: np.ndarray, width: int, height: int, class_names: tuple[str, ...]) -> None:
        assert np.asarray(K).shape == (3, 3), np.asarray(K).shape
        self.config = config
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = int(width), int(height)
        self.class_names = tuple(class_names)
        self.device = torch.device(config.device)
        torch.set_num_threads(config.num_threads)
        # The first torch.optim optimiser of a process imports torch._dynamo (one to two
        # seconds): here at start-up rather than inside the first keyframe's optimisation.
        importlib.import_module("torch._dynamo")
        #: With ``predict_on: every_frame``, runs each frame's prediction while the tracker
        #: registers the frame (:meth:`step`).
        self._prediction_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gs4-prediction")
        self._stage = config.stage
        self.opt_iterations = config.optimiser.iterations
        self._build()

    # -- construction ------------------------------------------------------------------
    def _build(self) -> None:
        cfg = self.config
        self.tracker = make_tracker(cfg.tracker)
        self.predictor = None
        self.refiner = None
        num_classes = len(self.class_names)
        feature_dim = 0
        if cfg.mapper == "gs4":
            if cfg.predictor.kind == "learned":
                from gs4.models import load_predictor

                self.predictor = load_predictor(cfg.predictor.checkpoint or None, device=self.device, runtime=cfg.predictor.runtime)
                self.predictor.inference = cfg.predictor.apply(self.predictor.inference)
                if tuple(self.predictor.config.class_names) != self.class_names:
                    raise GS4Error(
                        f"the predictor was trained for classes {self.predictor.config.class_names}, the data has {list(self.class_names)}"
                    )
                feature_dim = self.predictor.feature_dim
                if cfg.refine:
                    from gs4.models.refiner import load_refiner

                    self.refiner = load_refiner(cfg.refiner.checkpoint or None, device=self.device, feature_dim=feature_dim)
            else:
                from gs4.models.backprojection import BackprojectionPredictor

                self.predictor = BackprojectionPredictor(num_classes=num_classes, feature_dim=0, device=self.device)
        self.map = GaussianMap(num_classes=num_classes, feature_dim=feature_dim, device=self.device)
        if cfg.mapper == "gs4":
            self.mapper = Mapper(cfg.mapping, self.refiner, self.map)
        else:
            self.mapper = BaselineMapper(cfg.baseline, self.map)
        #: Keyframes kept for the optimisation (frame index -> compact copy).
        self._stored: dict[int, KeptFrame] = {}
        #: Frame index -> the number of the last optimisation run that included it.
        self._optimised_in_run: dict[int, int] = {}
        #: Frame index -> exposure [6] of the frames that inserted Gaussians (:mod:`gs4.slam.exposure`),
        #: and the measurement steps from the first frame its exposure rests on (:meth:`_measure_exposure`).
        self._exposures: dict[int, np.ndarray] = {}
        self._exposure_steps: dict[int, float] = {}
        self._optimisation_runs = 0
        self._last_frame: Frame | None = None
        self._last_T: np.ndarray | None = None
        self.frames_processed = 0
        self.live_eval: list[dict] = []
        self.failures: list[str] = []
        self.seconds = {"tracking": 0.0, "prediction": 0.0, "mapping": 0.0, "optimisation": 0.0, "evaluation": 0.0}
        self.num_gaussians_history: list[tuple[int, int]] = []
        #: Poses of frames processed before a resume (the tracker restarts at the last one).
        self._prefix_trajectory: dict[int, np.ndarray] = {}
        self.last_frame_index: int | None = None

    def reset(self) -> None:
        """Drop the map, the trajectory and every stored frame."""
        self.tracker.close()
        self._build()

    def close(self) -> None:
        """End the tracker's background work (its edge-search thread); the system is not
        stepped afterwards. Idempotent."""
        self.tracker.close()
        self._prediction_pool.shutdown(wait=True)

    # -- settings that may change between steps ------------------------------------------
    @property
    def stage(self) -> int:
        return self._stage

    @stage.setter
    def stage(self, value: int) -> None:
        self._stage = check_stage(value)

    @property
    def num_gaussians(self) -> int:
        return len(self.map)

    @property
    def keyframe_indices(self) -> list[int]:
        return list(self.tracker.keyframe_indices)

    @property
    def optimisation_runs(self) -> int:
        """How many few-iteration optimisation runs there were since the start (or the last reset)."""
        return self._optimisation_runs

    @property
    def kept_keyframes(self) -> Mapping[int, KeptFrame]:
        """The keyframes kept for the optimisation, frame index -> compact copy (read-only)."""
        return MappingProxyType(self._stored)

    def trajectory(self) -> dict[int, np.ndarray]:
        """The current best T_world_camera [4, 4] of every tracked frame."""
        if self._prefix_trajectory:
            return {**self._prefix_trajectory, **self.tracker.trajectory()}
        return self.tracker.trajectory()

    # -- the step ---------------------------------------------------------------------
    def step(self, frame: Frame) -> StepResult:
        """Track, predict, map and (when triggered) optimise one frame."""
        if (frame.width, frame.height) != (self.width, self.height):
            raise GS4Error(f"frame {frame.index} is {frame.width}x{frame.height}, the system runs at {self.width}x{self.height}")
        cfg = self.config
        timings: dict[str, float] = {}
        has_depth = bool((frame.depth > 0).any())
        # On every frame the prediction cannot wait for the tracker to say whether it is a
        # keyframe. It needs the pose only to place its Gaussians, a rigid motion: it runs in
        # the camera frame while the tracker registers the frame (both release the GIL), and
        # is moved to the world afterwards. On keyframes it runs after the tracker, at the pose.
        predicting = cfg.mapper == "gs4" and has_depth
        every_frame = cfg.predict_on == "every_frame"
        prediction = self._prediction_pool.submit(self.predictor.predict, frame, stage=self._stage, T_world_camera=np.eye(4),
                                                  semantics=cfg.semantics) if predicting and every_frame else None
        t0 = time.perf_counter()
        try:
            track = self.tracker.track(frame)
        finally:
            t1 = time.perf_counter()
            timings["tracking"] = t1 - t0
            self.seconds["tracking"] += timings["tracking"]
            if prediction is not None:
                wait([prediction])
        waited = time.perf_counter() - t1
        T = np.asarray(track.T_world_camera, dtype=np.float64)
        if track.ok and not has_depth:
            track.ok, track.message = False, f"frame {frame.index}: no valid depth; the frame is skipped"
        if not track.ok or not np.isfinite(T).all():
            # Keep the last good map: nothing from this frame enters it.
            self.failures.append(f"frame {frame.index}: {track.message}")
            self.frames_processed += 1
            self.last_frame_index = frame.index
            return StepResult(frame.index, T, False, track.message, False, [], np.zeros(0, np.int64), len(self.map), timings=timings,
                              tracking_fitness=float(track.fitness))

        touched: list[np.ndarray] = []
        added = pruned = 0
        if track.corrections and len(self.map):
            touched.append(follow_pose_updates(self.map, track.pose_updates))
        if cfg.mapper == "gs4":
            t1 = time.perf_counter()
            if prediction is not None:
                predicted = camera_to_world(prediction.result(), T)
            elif predicting and track.is_keyframe:
                predicted = self.predictor.predict(frame, stage=self._stage, T_world_camera=T, semantics=cfg.semantics)
            else:
                predicted = Gaussians.empty(self.map.num_classes, self.map.feature_dim, device=self.device)
            timings["prediction"] = waited + time.perf_counter() - t1
            t2 = time.perf_counter()
            exposure = self._measure_exposure(frame, T) if cfg.exposure and len(predicted) else None
            update = self.mapper.integrate(frame, T, predicted, refine=cfg.refine and self.refiner is not None, exposure=exposure)
            timings["mapping"] = time.perf_counter() - t2
            added, pruned = update.added, update.pruned
            if exposure is not None:
                self._exposures[frame.index] = exposure
        else:
            timings["prediction"] = 0.0
            t2 = time.perf_counter()
            update = self.mapper.integrate(frame, T)
            timings["mapping"] = time.perf_counter() - t2
            added, pruned = update.added, update.pruned
        touched.append(update.touched_frame_ids)
        self.seconds["prediction"] += timings["prediction"]
        self.seconds["mapping"] += timings["mapping"]

        self._last_frame, self._last_T = frame, T.copy()
        if track.is_keyframe:
            self._stored[frame.index] = KeptFrame.of(frame)
        corrected = sorted(track.corrections)

        opt_iters = 0
        timings["optimisation"] = 0.0
        if cfg.mapper == "gs4" and self.opt_iterations > 0 and len(self.map):
            from gs4.slam.optimiser import needs_optimisation

            # After pose corrections (the paper's trigger) and after every new keyframe.
            if track.is_keyframe or needs_optimisation(track.correction_sizes, cfg.optimiser):
                report = self._optimise(self.opt_iterations, correction_sizes=track.correction_sizes)
                opt_iters = report.iterations
                timings["optimisation"] = report.seconds
                touched.append(report.touched_frame_ids)
                corrected = sorted(set(corrected) | set(report.frames) - {frame.index})
        self.seconds["optimisation"] += timings["optimisation"]
        # The frame's final pose: the tracker's, unless the optimisation refined it.
        T_final = self.trajectory().get(frame.index, T) if opt_iters else T

        ev = None
        if cfg.eval.live and frame.index % cfg.eval.every == 0:
            t3 = time.perf_counter()
            from gs4.slam.evaluation import evaluate_frame

            ev = evaluate_frame(self, frame, T_final, semantics=cfg.semantics)
            ev["frame"] = frame.index
            self.live_eval.append(ev)
            timings["evaluation"] = time.perf_counter() - t3
            self.seconds["evaluation"] += timings["evaluation"]

        self.frames_processed += 1
        self.last_frame_index = frame.index
        self.num_gaussians_history.append((frame.index, len(self.map)))
        ids = np.unique(np.concatenate(touched)) if touched else np.zeros(0, np.int64)
        return StepResult(
            frame_index=frame.index,
            T_world_camera=T_final,
            tracking_ok=True,
            tracker_message=track.message,
            is_keyframe=track.is_keyframe,
            corrected_frames=corrected,
            touched_frame_ids=ids.astype(np.int64),
            num_gaussians=len(self.map),
            added=added,
            pruned=pruned,
            optimised_iterations=opt_iters,
            timings=timings,
            eval=ev,
            tracking_fitness=float(track.fitness),
        )

    def finish(self) -> np.ndarray:
        """End of the sequence: the tracker completes what is still pending (the open3d
        tracker's edge search for its last keyframe, and the pose-graph solve that calls
        for), Gaussians follow the keyframes it corrected, and ``final_optimise_passes`` passes
        of the optimisation go over every stored keyframe and the last frame
        (:meth:`final_optimise_groups`, ``final_optimise_steps`` steps per run). Returns the
        creating-frame ids of the Gaussians that changed [T] int64 (what a viewer must re-send)."""
        t0 = time.perf_counter()
        move = len(self.map) > 0
        done = self.tracker.finish()
        changed = [follow_pose_updates(self.map, done.pose_updates) if done.corrections and move else np.zeros(0, np.int64)]
        self.seconds["tracking"] += time.perf_counter() - t0
        if self.config.mapper == "gs4" and self.opt_iterations > 0 and len(self.map) and self._last_frame is not None:
            steps = self.config.final_optimise_steps
            try:
                for _ in range(self.config.final_optimise_passes):
                    for group in self.final_optimise_groups():
                        report = self._optimise(steps, group, views_per_step=len(group))
                        self.seconds["optimisation"] += report.seconds
                        changed.append(np.asarray(report.touched_frame_ids, np.int64))
            except TrackingError as exc:  # the optimiser left the map as it was: keep it, note why
                self.failures.append(f"final optimisation stopped: {exc}")
        return np.unique(np.concatenate(changed)).astype(np.int64)

    def final_optimise_groups(self) -> list[list[int]]:
        """One pass of the final optimisation: the last frame and the stored keyframes, the
        least recently optimised first (never optimised first of all), in groups of
        ``final_optimise_views_per_step`` frames (0: ``optimiser.views_per_step``; top_k + 1 when
        that is 0 too), one optimisation run each, every view rendered at every step. A pass
        gives every frame the same steps, however long the sequence."""
        if self._last_frame is None:
            return []
        oc = self.config.optimiser
        size = self.config.final_optimise_views_per_step or oc.views_per_step or oc.top_k + 1
        last = self._last_frame.index
        rest = sorted((i for i in self._optimisable(self.trajectory()) if i != last), key=lambda i: (self._optimised_in_run.get(i, -1), i))
        order = [last, *rest]
        return [sorted(order[j:j + size]) for j in range(0, len(order), size)]

    def _measure_exposure(self, frame: Frame, T_world_camera: np.ndarray) -> np.ndarray:
        """The exposure [6] of a frame about to be mapped at T_world_camera [4, 4]
        (:func:`gs4.slam.exposure.relative_exposure`), and the steps it rests on recorded:
        measured against the latest kept keyframe and the ``EXPOSURE_OLD_REFERENCES`` older
        ones nearest in pose, each measurement scaling that keyframe's exposure, and the
        results averaged (log gains) with weights 1 / (s + 1), s being the steps of
        measurement from the first keyframe that a reference's exposure rests on (the new
        frame's s: 1 / the sum of the weights). A chain of measurements drifts with its
        length: a camera back where the first keyframes were is measured against them, not
        only along the whole way it came. The map's own exposure for the first frame."""
        traj = self.trajectory()
        refs = [i for i in self._stored if i in self._exposures and i in traj and i != frame.index]
        if not refs:
            self._exposure_steps[frame.index] = 0.0
            return IDENTITY.copy()
        T = np.asarray(T_world_camera, dtype=np.float64)
        latest = max(refs)

        def distance(i: int) -> float:  # 1 m ~ 45 degrees, as the tracker ranks its candidates
            metres, degrees = view_distance(traj[i], T)
            return metres + degrees / 45.0

        older = sorted((distance(i), i) for i in refs if i != latest)
        chosen = [latest] + [i for d, i in older[:EXPOSURE_OLD_REFERENCES] if d < 1.0]
        logs, weights = [], []
        for ref in chosen:
            ref_frame = self._stored[ref].frame()
            e, n = relative_exposure(frame.rgb, frame.depth, frame.K, ref_frame.rgb, ref_frame.depth, np.linalg.inv(traj[ref]) @ T,
                                     self._exposures[ref], return_pixels=True)
            if n == 0 and ref != latest:  # no overlap: the latest keyframe's exposure still carries over
                continue
            logs.append(np.r_[np.log(e[:3]), e[3:]])
            weights.append(1.0 / (self._exposure_steps.get(ref, 0.0) + 1.0))
        w = np.asarray(weights)
        fused = (w / w.sum()) @ np.asarray(logs)
        self._exposure_steps[frame.index] = 1.0 / float(w.sum())
        return np.r_[np.exp(fused[:3]), fused[3:]]

    # -- optimisation -----------------------------------------------------------------
    def _optimisable(self, traj: dict[int, np.ndarray]) -> dict[int, KeptFrame | Frame]:
        """The frames an optimisation run can take: the stored keyframes with a pose in ``traj``, and the last frame."""
        known: dict[int, KeptFrame | Frame] = {i: f for i, f in self._stored.items() if i in traj}
        if self._last_frame is not None:
            known[self._last_frame.index] = self._last_frame
        return known

    def _optimise(self, iterations: int, chosen: list[int] | None = None, correction_sizes: dict[int, tuple[float, float]] | None = None,
                  views_per_step: int = 0) -> OptimiseReport:
        """``iterations`` steps on the frames ``chosen`` (None: :func:`gs4.slam.optimiser.select_frames`'
        top-k by ``correction_sizes``, or the latest and the least recently optimised keyframes, plus
        the last frame); poses and exposures fed back. views_per_step > 0 overrides
        ``optimiser.views_per_step`` for this run."""
        from gs4.slam.optimiser import optimise, select_frames

        oc = self.config.optimiser
        if views_per_step > 0:
            oc = replace(oc, views_per_step=views_per_step)
        traj = self.trajectory()
        # Kept keyframes become Frames only once chosen (a few per call, not every keyframe).
        known = self._optimisable(traj)
        if chosen is None and self._last_frame is not None:
            sizes = {i: v for i, v in (correction_sizes or {}).items() if i in known}
            chosen = select_frames(sizes, self._last_frame.index, oc, [i for i in self.keyframe_indices if i in known], self._optimised_in_run)
        chosen = [i for i in chosen or [] if i in known]
        if not chosen:
            return OptimiseReport(0, [], [], 0.0, np.zeros(0, np.int64))
        self._optimisation_runs += 1
        for i in chosen:
            self._optimised_in_run[i] = self._optimisation_runs
        frames = [f.frame() if isinstance(f, KeptFrame) else f for f in (known[i] for i in chosen)]
        Ts = np.stack([traj.get(i, self._last_T) for i in chosen])
        exposures = np.stack([self.exposure_of(i) for i in chosen]) if self._exposures else None
        t0 = time.perf_counter()
        result = optimise(self.map, frames, Ts, iterations, oc, exposures=exposures)
        seconds = time.perf_counter() - t0
        # The first mapped frame's exposure stays the map's own (it fixes the map's colours).
        first = min(self._exposures) if self._exposures else None
        for i, e in zip(chosen, result.exposures):
            if i in self._exposures and i != first:
                self._exposures[i] = e
        if oc.optimise_poses:
            try:
                self.tracker.apply_refined_poses({i: np.asarray(T) for i, T in zip(chosen, result.T_world_cameras)})
            except TrackingError as exc:
                self.failures.append(f"pose feedback rejected: {exc}")
        return OptimiseReport(iterations, chosen, [float(v) for v in result.losses], seconds, result.touched_frame_ids)

    def optimise_now(self, iterations: int, views_per_step: int = 0) -> OptimiseReport:
        """Run ``iterations`` optimisation steps on the top-k stored keyframes and the last frame
        (views_per_step > 0: that many of them per step, instead of ``optimiser.views_per_step``)."""
        if iterations < 1:
            raise GS4Error(f"optimise_now: iterations must be >= 1, got {iterations}")
        if not len(self.map) or self._last_frame is None:
            return OptimiseReport(0, [], [], 0.0, np.zeros(0, np.int64))
        report = self._optimise(iterations, views_per_step=views_per_step)
        self.seconds["optimisation"] += report.seconds
        return report

    # -- reading the map ----------------------------------------------------------------
    def exposure_of(self, index: int) -> np.ndarray:
        """Frame ``index``'s exposure [6] (gain r, g, b, bias r, g, b; :func:`gs4.slam.exposure.exposure_at`
        of the mapped frames'): what a render must go through to look like that frame."""
        return exposure_at(self._exposures, index)

    def snapshot(self, frame_ids: np.ndarray | None = None) -> MapSnapshot:
        """Numpy copies of all Gaussians, or of those created by ``frame_ids`` [T]."""
        g = self.map.view()
        if frame_ids is not None and len(g):
            g = g.select(rows_of_frames(g.frame_id, np.asarray(frame_ids, dtype=np.int64)))
        with torch.no_grad():
            R = quat_to_rotmat(g.quats)
            S = g.scales
            cov = (R * (S * S)[:, None, :]) @ R.transpose(-1, -2)
            if g.num_classes and len(g):
                prob = torch.softmax(g.sem_logits, dim=-1)
                conf, labels = prob.max(dim=-1)
            else:
                conf = torch.zeros(len(g))
                labels = torch.zeros(len(g), dtype=torch.int64)
            return MapSnapshot(
                means=g.means.cpu().numpy().astype(np.float32),
                covariances=cov.cpu().numpy().astype(np.float32),
                rgb=g.colors.clamp(0, 1).cpu().numpy().astype(np.float32),
                opacities=g.opacities.cpu().numpy().astype(np.float32),
                labels=labels.cpu().numpy().astype(np.int64),
                label_conf=conf.cpu().numpy().astype(np.float32),
                frame_id=g.frame_id.cpu().numpy().astype(np.int64),
                refine_count=g.refine_count.cpu().numpy().astype(np.int64),
                version=self.map.version,
                measured=g.measured.cpu().numpy().astype(bool),
            )

    @torch.no_grad()
    def render_view(self, T_world_camera: np.ndarray, K: np.ndarray | None = None, width: int | None = None, height: int | None = None,
                    exposure: np.ndarray | None = None) -> RenderedView:
        """Render RGB, depth, semantics and alpha of the map at a camera. T_world_camera [4, 4], K [3, 3];
        exposure [6]: the RGB through it (e.g. :meth:`exposure_of` a frame), None: the map's own colours."""
        from gs4.data.classes import UNLABELLED

        K = self.K if K is None else np.asarray(K)
        w = self.width if width is None else int(width)
        h = self.height if height is None else int(height)
        g = self.map.view()
        if len(g) == 0:
            z = np.zeros((h, w), np.float32)
            return RenderedView(np.zeros((h, w, 3), np.float32), z, np.full((h, w), UNLABELLED, np.int64), z.copy())
        dev = g.means.device
        T = torch.as_tensor(np.asarray(T_world_camera), dtype=torch.float32, device=dev)
        colors = torch.cat([g.colors, g.sem_logits], dim=-1) if g.num_classes else g.colors
        Ks = torch.as_tensor(K, dtype=torch.float32, device=dev)[None]
        out, alpha, depth = rasterize(g.means, g.quats, g.scales, g.opacities, colors, invert_se3(T)[None], Ks, w, h, K_convention="opencv")
        rgb = out[..., :3]
        if exposure is not None:
            rgb = apply_exposure(rgb, alpha, torch.as_tensor(check_exposure(exposure, "render_view: exposure"), device=dev)[None])
        a = alpha[0, ..., 0]
        d = torch.where(a > 1e-3, depth[0, ..., 0] / a.clamp_min(1e-3), torch.zeros_like(a))
        if g.num_classes:
            sem = out[0, ..., 3:].argmax(dim=-1)
            sem = torch.where(a > 0.5, sem, torch.full_like(sem, UNLABELLED))
        else:
            sem = torch.full((h, w), UNLABELLED, dtype=torch.int64)
        return RenderedView(
            rgb=rgb[0].clamp(0, 1).cpu().numpy(),
            depth=d.cpu().numpy(),
            semantic=sem.cpu().numpy().astype(np.int64),
            alpha=a.cpu().numpy(),
        )

    # -- persistence --------------------------------------------------------------------
    def meta(self) -> dict:
        from gs4.config import to_dict
        from gs4.io import encode_trajectory

        return {
            "trajectory": encode_trajectory(self.trajectory()),
            "frames_processed": self.frames_processed,
            "last_frame_index": self.last_frame_index,
            "num_gaussians_history": [list(h) for h in self.num_gaussians_history],
            "class_names": list(self.class_names),
            "stage": self._stage,
            "exposures": {str(i): [float(v) for v in e] for i, e in sorted(self._exposures.items())},
            "exposure_steps": {str(i): float(n) for i, n in sorted(self._exposure_steps.items())},
            "K": self.K.tolist(),
            "width": self.width,
            "height": self.height,
            "config": to_dict(self.config),
        }

    def save(self, path: str | Path, extra_meta: dict | None = None) -> None:
        """Write the map and trajectory (atomically) so a run can be resumed or exported."""
        from gs4.io import save_map

        save_map(path, self.map, {**self.meta(), **(extra_meta or {})})

    def resume(self, path: str | Path, last_frame: Frame) -> dict:
        """Continue a saved run: its map and trajectory come back; the tracker restarts at
        the saved pose of ``last_frame`` (the last frame the saved run processed), which is
        tracked again as the new anchor but not mapped again. Returns the saved meta.
        """
        from gs4.errors import CheckpointError
        from gs4.io import decode_trajectory, load_map

        g, meta = load_map(path, device=self.device, num_classes=self.map.num_classes, feature_dim=self.map.feature_dim)
        if (meta.get("width"), meta.get("height")) != (self.width, self.height) or tuple(meta.get("class_names", ())) != self.class_names:
            raise CheckpointError(
                f"{path}: saved at {meta.get('width')}x{meta.get('height')} with classes {meta.get('class_names')}; "
                f"this run is {self.width}x{self.height} with {list(self.class_names)}"
            )
        last = meta.get("last_frame_index")
        traj = decode_trajectory(meta["trajectory"])
        if last is None or last not in traj or last != last_frame.index:
            raise CheckpointError(f"{path}: its last processed frame is {last}, but frame {last_frame.index} was given to resume from")
        try:
            exposures = {int(i): check_exposure(e, f"exposure of frame {i}") for i, e in meta.get("exposures", {}).items()}
            exposure_steps = {int(i): float(n) for i, n in meta.get("exposure_steps", {}).items()}
        except (ValueError, TypeError, AttributeError) as exc:
            raise CheckpointError(f"{path}: 'exposures' must map frame indices to 6 numbers (gain r, g, b > 0, bias r, g, b) and "
                                  f"'exposure_steps' frame indices to numbers: {exc}") from exc
        self.map.replace_all(g)
        self.tracker.close()
        self.tracker = make_tracker(replace(self.config.tracker, anchor_first_to_gt=True))
        anchor = replace(last_frame, T_world_camera=traj[last])
        track = self.tracker.track(anchor)
        if not track.ok:
            raise TrackingError(f"frame {last}: cannot restart tracking from the saved pose: {track.message}")
        self._prefix_trajectory = {i: T for i, T in traj.items() if i != last}
        self._exposures, self._exposure_steps = exposures, exposure_steps
        self._stored = {last: KeptFrame.of(last_frame)}
        self._last_frame, self._last_T = last_frame, traj[last]
        self.frames_processed = int(meta.get("frames_processed", len(traj)))
        self.last_frame_index = last
        self.num_gaussians_history = [tuple(h) for h in meta.get("num_gaussians_history", [])]
        return meta

    def export_ply(self, out_dir: str | Path, name: str = "map") -> tuple[Path, Path]:
        """Write ``{name}.ply`` (RGB) and ``{name}_semantic.ply`` (class palette) atomically."""
        from gs4.io import write_ply

        out_dir = Path(out_dir)
        g = self.map.view().clone()
        rgb_path = out_dir / f"{name}.ply"
        sem_path = out_dir / f"{name}_semantic.ply"
        write_ply(rgb_path, g)
        write_ply(sem_path, g, semantic=True)
        return rgb_path, sem_path
