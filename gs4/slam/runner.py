"""The frame loop: a SLAM system driven over the selected frames of one sequence.

Both ``gs4 run`` (:mod:`gs4.slam.run_cli`) and the viewer's worker thread
(:mod:`app.worker`) run a sequence through a :class:`SequenceRunner`::

    run = SequenceRunner.open("synthetic:frames=10", load_system_config())
    while not run.done:
        frame, result = run.step()   # sequence[i] -> SLAMSystem.step (track, predict, map, optimise)
    run.finish()                     # the tracker's pending work and the final optimisation runs
    run.system.export_ply("out")     # the map as PLY; run.save("out/map.pt") to resume later
    run.close()

``open`` opens the data with :func:`gs4.data.open_sequence` and builds the
:class:`~gs4.slam.system.SLAMSystem`; the runner takes every ``data.stride``-th frame, at
most ``data.frames`` of them, and keeps what a run reports besides the map: the frames
processed, the reference poses and timestamps the frames carried, and the frames whose
step ran the optimisation. Frames keep their index in the sequence, so ``stride`` leaves
gaps in the trajectory rather than renumbering it.

While a frame's step runs, the next selected frame is read in a background thread (reading,
undistorting and resizing a Kinect frame takes 10-20 ms, and much of a step leaves a core
free), so the loop does not wait for the disk.
"""

from __future__ import annotations

import bisect
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gs4.data.frame import Frame
from gs4.errors import DataError, GS4Error

__all__ = ["SequenceRunner", "FrameReadError", "Finished", "select_frames"]


def select_frames(num_frames: int, frames: int = 0, stride: int = 1) -> list[int]:
    """Every ``stride``-th index of ``num_frames``, at most ``frames`` of them (0 = all)."""
    if stride < 1 or frames < 0:
        raise GS4Error(f"select_frames: expected stride >= 1 and frames >= 0, got stride={stride}, frames={frames}")
    indices = list(range(0, num_frames, stride))
    return indices[:frames] if frames > 0 else indices


class FrameReadError(DataError):
    """A frame of the sequence could not be read. The runner stays at that frame; what was
    processed before it is intact (a run can stop there and keep its results)."""

    def __init__(self, index: int, cause: Exception) -> None:
        super().__init__(str(cause))
        self.index = int(index)


@dataclass(frozen=True)
class Finished:
    """What :meth:`SequenceRunner.finish` did."""

    moved_frame_ids: np.ndarray  # [T] int64 creating-frame ids of the Gaussians that changed
    warnings: tuple[str, ...]  # what the end-of-sequence work could not do (the map is kept as it was)


class SequenceRunner:
    """Steps one SLAM system through the selected frames of one sequence.

    sequence: a :class:`gs4.data.Sequence` (``len``, ``[i] -> Frame``, ``K``, ``width``,
    ``height``, ``class_names``); system: a :class:`~gs4.slam.system.SLAMSystem` built for
    that camera. ``frames`` / ``stride`` select the frames (see :func:`select_frames`).
    """

    def __init__(self, sequence: Any, system: Any, *, frames: int = 0, stride: int = 1, name: str = "") -> None:
        self._sequence = sequence
        self._system = system
        self.name = name or str(getattr(sequence, "name", ""))
        self.indices: tuple[int, ...] = tuple(select_frames(len(sequence), frames, stride))
        self._reader: ThreadPoolExecutor | None = None
        self._ahead: tuple[int, Future] | None = None  # (sequence index, its read in flight)
        self._clear()

    @classmethod
    def open(cls, spec: str | Path, config: Any, *, width: int | None = None, height: int | None = None,
             sequence: Any = None) -> "SequenceRunner":
        """Open ``spec`` (a dataset folder or ``synthetic:...``) at ``width`` x ``height``
        (default: ``config.data``'s) and build a SLAM system from ``config`` (a
        :class:`~gs4.slam.config.SystemConfig`). ``sequence``: an already opened sequence
        to use instead of opening ``spec`` again."""
        from gs4.data import open_sequence
        from gs4.slam.system import SLAMSystem

        if sequence is None:
            w = config.data.width if width is None else width
            h = config.data.height if height is None else height
            sequence = open_sequence(spec, width=w, height=h)
        system = SLAMSystem(config, K=sequence.K, width=sequence.width, height=sequence.height, class_names=sequence.class_names)
        return cls(sequence, system, frames=config.data.frames, stride=config.data.stride, name=str(spec))

    def _clear(self) -> None:
        self._position = 0
        self._processed: list[int] = []
        self._optimised_at: list[int] = []
        self._reference: dict[int, np.ndarray] = {}
        self._timestamps: dict[int, float] = {}
        self._finished = False
        self._resumed_frames = 0
        self._drop_ahead()

    # -- what the runner holds (read-only views) ---------------------------------------
    @property
    def sequence(self) -> Any:
        return self._require(self._sequence)

    @property
    def system(self) -> Any:
        return self._require(self._system)

    def __len__(self) -> int:
        """How many frames the selection holds."""
        return len(self.indices)

    @property
    def position(self) -> int:
        """How many selected frames are behind (the next frame is ``indices[position]``)."""
        return self._position

    @property
    def done(self) -> bool:
        return self._position >= len(self.indices)

    @property
    def next_index(self) -> int | None:
        """The sequence index of the next frame, or None at the end."""
        return None if self.done else self.indices[self._position]

    @property
    def processed(self) -> list[int]:
        """Sequence indices of every processed frame (a resumed run's earlier ones first)."""
        return list(self._processed)

    @property
    def resumed_frames(self) -> int:
        """How many of :attr:`processed` came from the run :meth:`resume` continued."""
        return self._resumed_frames

    @property
    def optimised_at(self) -> list[int]:
        """Frames whose step ran the few-iteration optimisation (this session's steps)."""
        return list(self._optimised_at)

    @property
    def reference(self) -> dict[int, np.ndarray]:
        """Frame index -> the reference T_world_camera [4, 4] the frame carried (ground truth
        or the dataset's poses); frames without one are missing."""
        return dict(self._reference)

    @property
    def timestamps(self) -> dict[int, float]:
        """Frame index -> the frame's timestamp in seconds."""
        return dict(self._timestamps)

    # -- the loop ------------------------------------------------------------------------
    def step(self) -> tuple[Frame, Any]:
        """Read the next selected frame and run :meth:`SLAMSystem.step` on it.

        Returns the frame and its :class:`~gs4.slam.system.StepResult`. An unreadable frame
        raises :class:`FrameReadError` and leaves the runner where it was.
        """
        system = self.system
        if self.done:
            raise GS4Error(f"{self.name}: every selected frame ({len(self)}) has been processed")
        i = self.indices[self._position]
        try:
            frame = self._read(i)
        except DataError as exc:
            raise FrameReadError(i, exc) from exc
        self._read_ahead(self._position + 1)
        result = system.step(frame)
        self._position += 1
        self._finished = False
        if frame.T_world_camera is not None:
            self._reference[i] = frame.T_world_camera
        self._timestamps[i] = frame.timestamp
        self._processed.append(i)
        if result.optimised_iterations:
            self._optimised_at.append(i)
        return frame, result

    def finish(self) -> Finished:
        """End of the frames: :meth:`SLAMSystem.finish` (the tracker's pending loop-closure
        search and pose-graph solve, the final optimisation runs), once after the last step.
        Does nothing when no frame was processed or it already ran."""
        system = self.system
        if self._finished or not self._processed:
            return Finished(np.zeros(0, np.int64), ())
        n_failures = len(system.failures)
        moved = np.asarray(system.finish(), dtype=np.int64)
        self._finished = True
        return Finished(moved, tuple(system.failures[n_failures:]))

    def reset(self) -> None:
        """Back to the first selected frame with an empty map and trajectory."""
        self.system.reset()
        self._clear()

    # -- persistence ----------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the map, the trajectory and what :meth:`resume` needs besides (atomically)."""
        from gs4.io import encode_trajectory

        meta = {"reference_trajectory": encode_trajectory(self._reference), "timestamps": {str(k): v for k, v in self._timestamps.items()}}
        self.system.save(path, meta)

    def resume(self, path: str | Path) -> None:
        """Continue the run saved at ``path`` (by :meth:`save`, on the same data and config):
        its map, trajectory, reference poses and timestamps come back, and the next step is
        the first selected frame after the last one it processed."""
        from gs4.io import decode_trajectory, load_map

        _, saved = load_map(path)
        last = saved.get("last_frame_index")
        if last is None or not 0 <= int(last) < len(self.sequence):
            raise DataError(f"{path}: its last processed frame ({last}) is not a frame of {self.name}")
        last = int(last)
        self.system.resume(path, self.sequence[last])
        self._clear()
        self._processed = sorted(decode_trajectory(saved["trajectory"]))
        self._resumed_frames = len(self._processed)
        self._reference = decode_trajectory(saved.get("reference_trajectory", {"indices": [], "T_world_camera": []}))
        self._timestamps = {int(k): float(v) for k, v in saved.get("timestamps", {}).items()}
        self._position = bisect.bisect_right(self.indices, last)

    def close(self) -> None:
        """Let go of the system and the sequence (the map, the kept keyframes, open files);
        the runner cannot be used afterwards. Closing the system ends the tracker's
        background thread; a frame being read ahead is waited for."""
        self._drop_ahead()
        if self._reader is not None:
            self._reader.shutdown(wait=True, cancel_futures=True)
            self._reader = None
        if self._system is not None:
            self._system.close()
        self._system = None
        self._sequence = None

    def __enter__(self) -> "SequenceRunner":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading ahead --------------------------------------------------------------------
    def _read(self, i: int) -> Frame:
        """Frame ``i``: the read ahead when it is that frame (its error, if any, raised
        here), otherwise read now."""
        if self._ahead is not None and self._ahead[0] == i:
            future, self._ahead = self._ahead[1], None
            return future.result()
        self._drop_ahead()
        return self.sequence[i]

    def _read_ahead(self, position: int) -> None:
        """Start reading the frame at ``position`` of the selection (nothing past its end)."""
        if position >= len(self.indices):
            return
        if self._reader is None:
            self._reader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gs4-read-ahead")
        j = self.indices[position]
        self._ahead = (j, self._reader.submit(self.sequence.__getitem__, j))

    def _drop_ahead(self) -> None:
        """Forget the frame read ahead (a reset or resume moves the position)."""
        if self._ahead is not None:
            self._ahead[1].cancel()
            self._ahead = None

    def _require(self, obj: Any) -> Any:
        if obj is None:
            raise GS4Error(f"{self.name}: the runner was closed")
        return obj
