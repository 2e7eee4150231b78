"""The SLAM worker: the one thread that owns the SLAM system, and through it the map.

GUI callbacks only :meth:`SLAMWorker.post` a :class:`~app.messages.Command`; the worker
handles the commands in order between steps, steps a :class:`gs4.slam.runner.SequenceRunner`
(the frame loop ``gs4 run`` uses too) and publishes :class:`~app.messages.ViewUpdate`
objects (numpy copies of what changed) to a publisher, the only thing the viewer ever sees
of the map.

Opening a sequence is a series of start-up steps (reading the sequence, its first frame,
loading the predictor, the CPU kernels: see :class:`StartupProgress`), each shown in the
status as it runs; the first frame's frustum and image are published as soon as it is read.

While playing, the scene is published at most ``AppConfig.scene_updates_per_s`` times a
second, and less often when one publication costs more than ``AppConfig.viewer_time_budget``
of the worker's time (so the viewer cannot slow the SLAM down by more than that): the
chunks touched in between are coalesced into one update. The image panel (which needs an
extra render) is refreshed at most ``AppConfig.panel_updates_per_s`` times a second. When
the worker stops (pause, end of a step request) everything pending is published at once.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from app.config import AppConfig
from app.export import export_run
from app.messages import (
    Command,
    CommandQueue,
    Export,
    ExportResult,
    LoadSequence,
    Optimise,
    PanelImages,
    Pause,
    Play,
    Publisher,
    Reset,
    SessionInfo,
    SetColourMode,
    SetSplatStyle,
    SetStage,
    ShowKeyframe,
    Shutdown,
    StartupStep,
    Step,
    StepSample,
    TogglePlay,
    ViewUpdate,
    WorkerState,
)
from app.load import LoadMeter
from app.splats import ChunkIndex
from gs4.data.frame import scale_intrinsics
from gs4.errors import GS4Error
from gs4.slam.runner import SequenceRunner

log = logging.getLogger("gs4.app")


class StartupProgress(Protocol):
    """What a runner factory reports while it opens a sequence."""

    def step(self, name: str) -> None:
        """A start-up step (``"loading the predictor"``) begins; the previous one ended."""

    def opened(self, sequence: Any) -> None:
        """The sequence is open: its first frame can be shown before the system is built."""


#: (spec, progress) -> a runner on that sequence (called in the worker thread).
RunnerFactory = Callable[[str, StartupProgress], SequenceRunner]


class SLAMWorker:
    """Runs the SLAM system in its own thread, driven by :class:`Command` objects.

    runner_factory(spec) -> SequenceRunner opens a sequence and builds a system (called in
    the worker thread). publisher receives :class:`ViewUpdate` objects (also in the worker
    thread). out_dir is the run's output folder (exports go under it).
    """

    def __init__(
        self,
        runner_factory: RunnerFactory,
        publisher: Publisher,
        config: AppConfig,
        *,
        data: str,
        out_dir: str | Path,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self._factory = runner_factory
        self._publisher = publisher
        self._config = config
        self._initial_spec = data
        self._out_dir = Path(out_dir)
        self._clock = clock
        self._queue = CommandQueue()
        self._index = ChunkIndex(config.chunk_frames)
        self._cond = threading.Condition()
        self._state = WorkerState(colour_mode=config.colour_mode, playing=config.play_on_start)
        self._thread = threading.Thread(target=self._run, name="gs4-slam-worker", daemon=True)
        self._run: SequenceRunner | None = None
        self._playing = config.play_on_start
        self._pending_steps = 0
        #: Seconds the worker spent on the viewer: map snapshots, panel renders, scene/GUI updates.
        self.publish_seconds = {"snapshot": 0.0, "panel": 0.0, "publish": 0.0}
        self._load = LoadMeter()
        self._preview: tuple[Any, np.ndarray, np.ndarray] | None = None  # (frame 0, its pose, thumbnail)
        self._clear_run_caches()

    def _clear_run_caches(self) -> None:
        self._dirty_chunks: set[int] = set()
        self._reset_pending = True
        self._session_pending: SessionInfo | None = None
        self._thumbnails: dict[int, np.ndarray] = {}
        self._reference: dict[int, np.ndarray] = {}
        self._T_align: np.ndarray | None = None
        self._current_frame = None
        self._T_current: np.ndarray | None = None
        self._step_times: deque[tuple[float, float]] = deque(maxlen=20)
        self._last_publish = -np.inf
        self._publish_cost: float | None = None  # running mean of one publication's seconds
        self._last_panel = -np.inf
        self._poses_dirty = True
        self._samples: list[StepSample] = []
        self._scene_depth: float | None = None
        self._shown_keyframe: tuple[int, Any] | None = None  # (frame index, the frame) on the panel
        if self._preview is not None:  # frame 0 stays on show until it is processed
            frame, T, thumb = self._preview
            self._thumbnails[int(frame.index)] = thumb
            self._current_frame, self._T_current = frame, T
            self._scene_depth = _median_depth(frame.depth)

    # -- the public side (any thread) ---------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def post(self, command: Command) -> None:
        """Queue a command for the worker (what GUI callbacks do)."""
        self._queue.put(command)

    def stop(self, timeout: float = 10.0) -> None:
        """Ask the worker to finish and wait for it."""
        if self._thread.is_alive():
            self._queue.put(Shutdown())
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def state(self) -> WorkerState:
        with self._cond:
            return self._state

    @property
    def sequence(self) -> Any:
        """The sequence being processed (read-only use; frames are immutable), or None."""
        run = self._run
        return None if run is None else run.sequence

    @property
    def out_dir(self) -> Path:
        return self._out_dir

    def wait_for(self, predicate: Callable[[WorkerState], bool], timeout: float) -> WorkerState:
        """Block until ``predicate(state)`` holds; raises TimeoutError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate(self._state):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"worker state did not reach the condition in {timeout} s; last state: {self._state}")
                self._cond.wait(min(left, 0.05))  # also re-check predicates on things outside the state
            return self._state

    # -- the worker thread ---------------------------------------------------------------
    def _set_state(self, **changes: Any) -> None:
        with self._cond:
            self._state = dataclasses.replace(self._state, **changes)
            self._cond.notify_all()

    def _run(self) -> None:
        self._guarded(lambda: self._open(self._initial_spec))
        self._guarded(lambda: self._publish(force=True))
        while True:
            busy = self._playing or self._pending_steps > 0
            command = self._queue.get(timeout=0 if busy else None)
            if isinstance(command, Shutdown):
                break
            if command is not None:
                self._guarded(lambda: self._handle(command))
            elif busy:
                self._guarded(self._step)
            if not (self._playing or self._pending_steps > 0) and len(self._queue) == 0:
                self._guarded(lambda: self._publish(force=True))
        if self._run is not None:
            self._run.close()
            self._run = None
        self._set_state(activity="stopped", playing=False)

    def _guarded(self, fn: Callable[[], None]) -> None:
        """Run ``fn``; an exception stops playing and is shown, the worker goes on."""
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - every failure is reported, the server stays up
            message = str(exc) if isinstance(exc, GS4Error) else f"{type(exc).__name__}: {exc}"
            if isinstance(exc, GS4Error):
                log.error("worker: %s", message)
            else:
                log.exception("worker: unexpected error")
            self._playing = False
            self._pending_steps = 0
            self._set_state(error=message, activity="error", playing=False)
            try:
                self._publisher.publish(ViewUpdate(state=self.state))
            except Exception:  # noqa: BLE001 - a broken publisher must not kill the worker
                log.exception("worker: publishing the error failed")

    def _handle(self, command: Command) -> None:
        if isinstance(command, TogglePlay):
            command = Pause() if self._playing else Play()
        if isinstance(command, Play):
            self._playing = True
            self._show_keyframe(None)
            self._set_state(playing=True, activity="playing", error=None)
        elif isinstance(command, Pause):
            self._playing = False
            self._pending_steps = 0
            self._set_state(playing=False, activity="paused")
        elif isinstance(command, Step):
            self._pending_steps += int(command.count)
            self._show_keyframe(None)
            self._set_state(activity=f"stepping {self._pending_steps} frame(s)", error=None)
        elif isinstance(command, SetStage):
            self._require_run().system.stage = int(command.stage)
            self._set_state(stage=int(command.stage))
        elif isinstance(command, Optimise):
            self._optimise(int(command.iterations))
        elif isinstance(command, SetColourMode):
            self._set_state(colour_mode=command.mode)
            self._publisher.publish(ViewUpdate(state=self.state))
        elif isinstance(command, SetSplatStyle):
            self._set_state(splat_shape=command.shape, splat_scale=float(command.scale))
            self._publisher.publish(ViewUpdate(state=self.state))
        elif isinstance(command, ShowKeyframe):
            self._show_keyframe(command.frame)
            self._publish(force=True)
        elif isinstance(command, Export):
            self._export(command)
        elif isinstance(command, Reset):
            self._reset()
        elif isinstance(command, LoadSequence):
            self._open(command.spec)
        else:
            raise TypeError(f"worker: unknown command {command!r}")

    def _require_run(self) -> SequenceRunner:
        if self._run is None:
            raise GS4Error("no sequence is loaded; load one first")
        return self._run

    def _open(self, spec: str) -> None:
        """A new runner on ``spec``; the old one stays in use when opening fails."""
        self._playing = False
        self._pending_steps = 0
        shown = str(spec) if self._run is None else self.state.sequence
        self._set_state(activity=f"loading {spec}", playing=False, error=None, sequence=shown, startup=())
        progress, old_preview = _Progress(self), self._preview
        try:
            run = self._factory(spec, progress)
        except Exception:
            progress.end()
            if progress.previewed and self._run is not None:
                self._preview = old_preview
                self._resend_everything()  # the preview replaced the old run's scene
            raise
        seconds = progress.end()
        if self._run is not None:
            self._run.close()
        self._run = run
        if not progress.previewed:
            self._preview = None
        self._clear_run_caches()
        self._reset_pending = not progress.previewed
        self._session_pending = _session_info(run)
        self._set_state(
            sequence=str(spec), frame=0, num_frames=len(run), num_gaussians=0, fps=0.0, last_psnr=None,
            last_psnr_frame=None, tracking_ok=None, tracker_message="", keyframes=0, optimise_runs=0,
            last_optimise="", stage=int(run.system.stage), activity="ready", playing=self._config.play_on_start, error=None,
            startup=(), started_in=seconds,
        )
        self._playing = self._config.play_on_start
        log.info("opened %s in %.1f s", spec, seconds)

    def _startup_step(self, name: str) -> None:
        now = time.monotonic()
        steps = list(self.state.startup)
        if steps and steps[-1].seconds is None:
            steps[-1] = dataclasses.replace(steps[-1], seconds=now - steps[-1].started)
        if name:
            steps.append(StartupStep(name, now))
        self._set_state(startup=tuple(steps), activity=f"starting: {name}" if name else self.state.activity)
        self._publisher.publish(ViewUpdate(state=self.state))

    def _show_preview(self, sequence: Any) -> None:
        """Publish the first frame (its frustum, thumbnail and input images) before the
        system exists, replacing whatever the scene showed."""
        frame = sequence[0]
        T = np.asarray(frame.T_world_camera, dtype=np.float64) if frame.T_world_camera is not None else np.eye(4)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            T = np.eye(4)  # where the tracker starts a trajectory without a reference pose
        thumb = _thumbnail(frame.rgb, self._config.thumbnail_width)
        self._preview = (frame, T, thumb)
        w = self._config.panel_width
        h = max(1, int(round(frame.height * w / frame.width)))
        panel = PanelImages(
            frame=int(frame.index), input_rgb=cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_AREA),
            input_depth=cv2.resize(frame.depth, (w, h), interpolation=cv2.INTER_NEAREST),
            rendered_rgb=None, rendered_depth=None, rendered_semantic=None,
        )
        session = SessionInfo(
            name=str(getattr(sequence, "name", "")), num_frames=len(sequence), K=np.asarray(sequence.K, dtype=np.float64),
            width=int(sequence.width), height=int(sequence.height), class_names=tuple(sequence.class_names),
        )
        self._publisher.publish(ViewUpdate(
            state=self.state, session=session, reset=True, keyframes={int(frame.index): T}, thumbnails={int(frame.index): thumb},
            T_world_current=T, scene_depth_m=_median_depth(frame.depth), panel=panel,
        ))

    def _resend_everything(self) -> None:
        run = self._run
        self._reset_pending = True
        self._session_pending = _session_info(run)
        self._dirty_chunks.update(self._index.chunks_of(np.asarray(run.processed, dtype=np.int64)).tolist())
        self._poses_dirty = True

    def _show_keyframe(self, frame: int | None) -> None:
        if frame is None:
            self._shown_keyframe = None
        else:
            run = self._require_run()
            if int(frame) not in set(int(k) for k in run.system.keyframe_indices):
                raise GS4Error(f"frame {frame} is not a keyframe of this run")
            self._shown_keyframe = (int(frame), run.sequence[int(frame)])
        self._set_state(shown_keyframe=None if frame is None else int(frame))

    def _reset(self) -> None:
        run = self._require_run()
        self._playing = False
        self._pending_steps = 0
        run.reset()
        self._clear_run_caches()
        self._reset_pending = True
        self._session_pending = _session_info(run)
        self._set_state(
            frame=0, num_gaussians=0, fps=0.0, last_psnr=None, last_psnr_frame=None, tracking_ok=None,
            tracker_message="", keyframes=0, activity="reset", playing=False, error=None,
        )

    def _step(self) -> None:
        run = self._require_run()
        if run.done:
            self._playing = False
            self._pending_steps = 0
            self._set_state(activity="finished", playing=False)
            return
        self._set_state(activity=f"tracking + mapping frame {run.next_index}")
        t0 = self._clock()
        frame, result = run.step()
        self._pending_steps = max(self._pending_steps - 1, 0)
        T = np.asarray(result.T_world_camera, dtype=np.float64)
        pose_ok = bool(result.tracking_ok) and T.shape == (4, 4) and bool(np.isfinite(T).all())
        if pose_ok:  # a lost frame keeps the last good camera
            self._current_frame = frame
            self._T_current = T
            self._scene_depth = _median_depth(frame.depth) or self._scene_depth
        self._dirty_chunks.update(self._index.chunks_of(np.asarray(result.touched_frame_ids)).tolist())
        self._poses_dirty = True
        if result.is_keyframe:
            self._thumbnails[int(frame.index)] = _thumbnail(frame.rgb, self._config.thumbnail_width)
        if frame.T_world_camera is not None and pose_ok:
            if self._T_align is None:
                # Show the reference in the estimate's world: align the first frames.
                self._T_align = self._T_current @ np.linalg.inv(frame.T_world_camera)
            self._reference[int(frame.index)] = self._T_align @ frame.T_world_camera
        changes: dict[str, Any] = dict(
            frame=run.position,
            num_gaussians=int(result.num_gaussians),
            tracking_ok=bool(result.tracking_ok),
            tracker_message=str(result.tracker_message),
        )
        ev = result.eval
        psnr = float(ev["psnr"]) if ev and ev.get("psnr") is not None else None
        if psnr is not None:
            changes.update(last_psnr=psnr, last_psnr_frame=int(frame.index))
        self._step_times.append((t0, self._clock()))
        fps = _fps(self._step_times)
        fitness = result.tracking_fitness
        self._samples.append(StepSample(
            frame=int(frame.index), fps=fps, num_gaussians=int(result.num_gaussians),
            tracking_fitness=float(fitness) if fitness is not None and result.tracking_ok else None, psnr=psnr,
        ))
        continuing = self._playing or self._pending_steps > 0
        self._publish(force=not continuing or len(self._queue) > 0, extra_state=changes)
        t1 = self._clock()
        st = self.state
        finished = run.done
        if finished:
            self._playing = False
            self._pending_steps = 0
            self._set_state(activity="finishing the sequence")
            ended = run.finish()
            for warning in ended.warnings:
                log.warning("worker: %s", warning)
            moved = ended.moved_frame_ids
            if len(moved):
                self._dirty_chunks.update(self._index.chunks_of(moved).tolist())
                self._poses_dirty = True
                self._publish(force=True)
        activity = "finished" if finished else ("playing" if self._playing else ("stepping" if self._pending_steps else "paused"))
        self._set_state(
            fps=fps, frames_stepped=st.frames_stepped + 1, busy_seconds=st.busy_seconds + (t1 - t0),
            activity=activity, playing=self._playing,
        )
        load = self._load.sample(self.state.busy_seconds, sum(self.publish_seconds.values()))
        if load is not None:
            self._set_state(cpu=load)

    def _optimise(self, iterations: int) -> None:
        run = self._require_run()
        if run.position == 0:
            raise GS4Error("Optimise: the map is empty; step at least one frame first")
        self._set_state(activity=f"optimising {iterations} iteration(s)")
        report = run.system.optimise_now(iterations)
        self._dirty_chunks.update(self._index.chunks_of(np.asarray(report.touched_frame_ids)).tolist())
        self._poses_dirty = True
        losses = list(getattr(report, "losses", []) or [])
        loss_text = f", loss {losses[0]:.4f} -> {losses[-1]:.4f}" if losses else ""
        text = f"{len(losses) or iterations} iteration(s){loss_text} in {float(report.seconds):.2f} s"
        st = self.state
        self._set_state(optimise_runs=st.optimise_runs + 1, last_optimise=text, activity="optimised", error=None)
        log.info("optimised: %s", text)

    def _export(self, command: Export) -> None:
        run = self._require_run()
        self._set_state(activity=f"exporting {command.name}")
        paths = export_run(run, self._out_dir, command.name)
        text = f"{', '.join(p.name for p in paths)} in {paths[0].parent}"
        self._set_state(last_export=text, activity="exported", error=None)
        log.info("exported %s", text)
        self._publisher.publish(ViewUpdate(state=self.state, export=ExportResult(paths, command.client_id, command.download)))

    def _publish(self, *, force: bool, extra_state: dict[str, Any] | None = None) -> None:
        """Send what changed, unless the last scene update is too recent (while playing)."""
        if extra_state:
            self._set_state(**extra_state)
        run = self._run
        now = self._clock()
        if not force and now - self._last_publish < self._publish_interval():
            return
        if run is None:
            self._publisher.publish(ViewUpdate(state=self.state))
            return
        system = run.system
        chunks = snapshot = None
        if self._dirty_chunks:
            chunks = np.array(sorted(self._dirty_chunks), dtype=np.int64)
            t = self._clock()
            snapshot = system.snapshot(frame_ids=self._index.frame_ids_of(chunks))
            self.publish_seconds["snapshot"] += self._clock() - t
            self._dirty_chunks.clear()
        keyframes = trajectory = None
        if self._poses_dirty:
            trajectory = {
                int(k): np.asarray(v, dtype=np.float64) for k, v in system.trajectory().items() if np.isfinite(v).all()
            }
            keyframes = {int(k): trajectory[int(k)] for k in system.keyframe_indices if int(k) in trajectory}
            if not keyframes and self._preview is not None:
                keyframes = {int(self._preview[0].index): self._preview[1]}
            self._poses_dirty = False
        panel = None
        want_panel = force or now - self._last_panel >= 1.0 / self._config.panel_updates_per_s
        if want_panel and (self._shown_keyframe is not None or (self._current_frame is not None and self._T_current is not None)):
            t = self._clock()
            panel = self._render_panel(system)
            self.publish_seconds["panel"] += self._clock() - t
            self._last_panel = now
        update = ViewUpdate(
            state=dataclasses.replace(self.state, keyframes=len(keyframes) if keyframes is not None else self.state.keyframes),
            session=self._session_pending,
            reset=self._reset_pending,
            chunks=chunks,
            snapshot=snapshot,
            keyframes=keyframes,
            thumbnails=self._thumbnails,
            trajectory=trajectory,
            reference=dict(self._reference) if self._reference else None,
            T_world_current=self._T_current,
            scene_depth_m=self._scene_depth,
            panel=panel,
            samples=tuple(self._samples),
        )
        self._samples.clear()
        if keyframes is not None:
            self._set_state(keyframes=len(keyframes))
        self._session_pending = None
        self._reset_pending = False
        t = self._clock()
        self._publisher.publish(update)
        self._last_publish = self._clock()
        self.publish_seconds["publish"] += self._last_publish - t
        cost = self._last_publish - now
        self._publish_cost = cost if self._publish_cost is None else 0.7 * self._publish_cost + 0.3 * cost

    def _publish_interval(self) -> float:
        """Seconds between scene updates while playing: at most ``scene_updates_per_s`` a
        second, and rarer when an update costs more than ``viewer_time_budget`` of the time."""
        interval = 1.0 / self._config.scene_updates_per_s
        if self._publish_cost is not None and self._config.viewer_time_budget > 0:
            interval = max(interval, self._publish_cost / self._config.viewer_time_budget)
        return interval

    def _render_panel(self, system: Any) -> PanelImages:
        """The current frame, or the keyframe picked on the timeline (at its pose now)."""
        frame, T = self._current_frame, self._T_current
        if self._shown_keyframe is not None:
            frame = self._shown_keyframe[1]
            T = system.trajectory().get(int(frame.index), T)
        w = self._config.panel_width
        h = max(1, int(round(frame.height * w / frame.width)))
        K = scale_intrinsics(frame.K, (frame.width, frame.height), (w, h))
        # Through the frame's exposure, so that the render and the input compare like for like.
        view = system.render_view(T, K, w, h, exposure=system.exposure_of(int(frame.index)))
        return PanelImages(
            frame=int(frame.index),
            keyframe=self._shown_keyframe is not None,
            input_rgb=cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_AREA),
            input_depth=cv2.resize(frame.depth, (w, h), interpolation=cv2.INTER_NEAREST),
            rendered_rgb=np.asarray(view.rgb, dtype=np.float32),
            rendered_depth=np.asarray(view.depth, dtype=np.float32),
            rendered_semantic=np.asarray(view.semantic, dtype=np.int64),
        )


def _session_info(run: SequenceRunner) -> SessionInfo:
    seq = run.sequence
    return SessionInfo(
        name=run.name, num_frames=len(run), K=np.asarray(seq.K, dtype=np.float64), width=int(seq.width),
        height=int(seq.height), class_names=tuple(seq.class_names),
    )


class _Progress:
    """The worker's side of :class:`StartupProgress`."""

    def __init__(self, worker: SLAMWorker) -> None:
        self._worker = worker
        self._t0 = time.monotonic()
        self.previewed = False

    def step(self, name: str) -> None:
        self._worker._startup_step(name)

    def opened(self, sequence: Any) -> None:
        self.step("reading the first frame")
        self._worker._show_preview(sequence)
        self.previewed = True

    def end(self) -> float:
        """Close the last step; returns the seconds since the start."""
        self._worker._startup_step("")
        return time.monotonic() - self._t0


def _fps(step_times: deque[tuple[float, float]]) -> float:
    """Frames per second over the recent (start, end) step times."""
    if len(step_times) >= 2:
        span = step_times[-1][1] - step_times[0][0]
        return len(step_times) / span if span > 0 else 0.0
    t0, t1 = step_times[-1]
    return 1.0 / (t1 - t0) if t1 > t0 else 0.0


def _median_depth(depth: np.ndarray) -> float | None:
    """Median of the valid depths (metres), on a sparse grid of pixels; None when none is valid."""
    d = np.asarray(depth)[::4, ::4]
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if d.size else None


def _thumbnail(rgb: np.ndarray, width: int) -> np.ndarray:
    """A small uint8 copy of an image for a keyframe frustum. [H, W, 3] float -> [h, w, 3] uint8"""
    h = max(1, int(round(rgb.shape[0] * width / rgb.shape[1])))
    small = cv2.resize(rgb, (width, h), interpolation=cv2.INTER_AREA)
    return (np.clip(small, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
