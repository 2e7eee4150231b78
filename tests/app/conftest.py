"""A small stand-in for ``gs4.slam.system.SLAMSystem`` with the same interface, so the
worker, the chunk bookkeeping and the publisher are tested without the networks.

It holds a numpy map: every frame adds ``PER_FRAME`` Gaussians created by that frame and
"refines" (recolours) the Gaussians of the previous frame, so a step touches two frame ids.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from gs4.data.frame import Frame
from gs4.slam.runner import SequenceRunner

PER_FRAME = 40
W, H = 32, 24


@dataclass
class FakeSnapshot:
    means: np.ndarray
    covariances: np.ndarray
    rgb: np.ndarray
    opacities: np.ndarray
    labels: np.ndarray
    label_conf: np.ndarray
    frame_id: np.ndarray
    refine_count: np.ndarray


@dataclass
class FakeStepResult:
    frame_index: int
    T_world_camera: np.ndarray
    tracking_ok: bool
    tracker_message: str
    is_keyframe: bool
    corrected_frames: list[int]
    touched_frame_ids: np.ndarray
    num_gaussians: int
    timings: dict = field(default_factory=dict)
    optimised_iterations: int = 0
    eval: dict | None = None
    tracking_fitness: float | None = None


@dataclass
class FakeReport:
    touched_frame_ids: np.ndarray
    losses: list[float]
    seconds: float


@dataclass
class FakeView:
    rgb: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray
    alpha: np.ndarray


def T_of(i: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (0.05 * i, 0.0, 0.0)
    return T


class FakeSequence:
    def __init__(self, n: int, name: str = "fake") -> None:
        self.n = n
        self.name = name
        self.K = np.array([[30.0, 0, W / 2 - 0.5], [0, 30.0, H / 2 - 0.5], [0, 0, 1]])
        self.width, self.height = W, H
        self.class_names = tuple(f"class{i}" for i in range(5))
        self.has_poses = True

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < self.n:
            raise IndexError(i)
        rng = np.random.default_rng(i)
        return Frame(
            rgb=rng.random((H, W, 3), dtype=np.float32),
            depth=np.full((H, W), 2.0, np.float32),
            K=self.K,
            T_world_camera=T_of(i),
            labels=None,
            index=i,
            timestamp=float(i),
        )


class FakeSystem:
    def __init__(self, fail_at: int | None = None) -> None:
        self.fail_at = fail_at
        self.stage = 2
        self.steps = 0
        self.optimise_calls: list[int] = []
        self.finish_calls = 0
        self.failures: list[str] = []
        self.close_calls = 0
        self.reset()

    def reset(self) -> None:
        self._map = {k: np.zeros((0,) + s, np.float32) for k, s in (("means", (3,)), ("rgb", (3,)), ("opacities", ()))}
        self._frame_id = np.zeros(0, np.int64)
        self._traj: dict[int, np.ndarray] = {}
        self.keyframe_indices: list[int] = []

    @property
    def num_gaussians(self) -> int:
        return int(self._frame_id.shape[0])

    def step(self, frame: Frame) -> FakeStepResult:
        i = frame.index
        if i == self.fail_at:
            raise RuntimeError(f"boom at frame {i}")
        rng = np.random.default_rng(100 + i)
        self._map["means"] = np.concatenate([self._map["means"], rng.normal(size=(PER_FRAME, 3)).astype(np.float32) * 0.3 + [0, 0, 2]])
        self._map["rgb"] = np.concatenate([self._map["rgb"], rng.random((PER_FRAME, 3), dtype=np.float32)])
        self._map["opacities"] = np.concatenate([self._map["opacities"], np.full(PER_FRAME, 0.8, np.float32)])
        self._frame_id = np.concatenate([self._frame_id, np.full(PER_FRAME, i, np.int64)])
        prev = self._frame_id == i - 1
        self._map["rgb"][prev] *= 0.9
        self._traj[i] = frame.T_world_camera.copy()
        keyframe = i % 3 == 0
        if keyframe:
            self.keyframe_indices.append(i)
        self.steps += 1
        touched = np.array([i - 1, i] if i > 0 else [i], np.int64)
        return FakeStepResult(
            frame_index=i, T_world_camera=frame.T_world_camera.copy(), tracking_ok=True, tracker_message="ok",
            is_keyframe=keyframe, corrected_frames=[], touched_frame_ids=touched, num_gaussians=self.num_gaussians,
            eval={"psnr": 20.0 + i} if i % 5 == 0 else None, tracking_fitness=0.9,
        )

    def snapshot(self, frame_ids: np.ndarray | None = None) -> FakeSnapshot:
        sel = np.ones(self.num_gaussians, bool) if frame_ids is None else np.isin(self._frame_id, frame_ids)
        n = int(sel.sum())
        cov = np.tile(np.eye(3, dtype=np.float32) * 1e-4, (n, 1, 1))
        return FakeSnapshot(
            means=self._map["means"][sel].copy(), covariances=cov, rgb=self._map["rgb"][sel].copy(),
            opacities=self._map["opacities"][sel].copy(), labels=(self._frame_id[sel] % 5).astype(np.int64),
            label_conf=np.ones(n, np.float32), frame_id=self._frame_id[sel].copy(), refine_count=np.zeros(n, np.int64),
        )

    def trajectory(self) -> dict[int, np.ndarray]:
        return dict(self._traj)

    def close(self) -> None:
        self.close_calls += 1

    def finish(self) -> np.ndarray:
        """As a late loop closure would: frame 0 moves, and its Gaussians with it."""
        self.finish_calls += 1
        self._map["means"][self._frame_id == 0] += 0.01
        self._traj[0] = self._traj[0].copy()
        self._traj[0][0, 3] += 0.01
        return np.array([0], np.int64)

    def optimise_now(self, iterations: int) -> FakeReport:
        self.optimise_calls.append(iterations)
        self._map["means"] += 0.001
        for k in self._traj:
            self._traj[k] = self._traj[k].copy()
            self._traj[k][1, 3] += 0.01
        return FakeReport(touched_frame_ids=np.unique(self._frame_id), losses=[0.5 - 0.1 * j for j in range(iterations)], seconds=0.01)

    def exposure_of(self, index: int) -> np.ndarray:
        return np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])

    def render_view(self, T_world_camera: np.ndarray, K: np.ndarray, width: int, height: int, exposure: np.ndarray | None = None) -> FakeView:
        return FakeView(
            rgb=np.full((height, width, 3), 0.5, np.float32), depth=np.full((height, width), 2.0, np.float32),
            semantic=np.ones((height, width), np.int64), alpha=np.ones((height, width), np.float32),
        )

    def export_ply(self, out_dir: Path, name: str) -> tuple[Path, Path]:
        out_dir = Path(out_dir)
        paths = (out_dir / f"{name}.ply", out_dir / f"{name}_semantic.ply")
        v = np.zeros(self.num_gaussians, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        v["x"], v["y"], v["z"] = self._map["means"].T
        for p in paths:
            PlyData([PlyElement.describe(v, "vertex")]).write(str(p))
        return paths


@pytest.fixture
def fake_factory():
    """factory(spec, progress=None, stride=1) -> a SequenceRunner on a FakeSystem, reporting
    its start-up steps to ``progress`` as the real factory does; spec 'fake:N' gives N
    frames, 'fail:K' fails at frame K, 'bad' raises. ``factory.systems`` / ``.sequences``
    keep the fakes it made, in order."""
    from gs4.errors import DataError

    made: list[SequenceRunner] = []
    systems: list[FakeSystem] = []
    sequences: list[FakeSequence] = []

    def factory(spec: str, progress=None, stride: int = 1) -> SequenceRunner:
        if progress is not None:
            progress.step("reading the sequence")
        if spec == "bad":
            raise DataError("bad: no such folder")
        kind, _, arg = spec.partition(":")
        n = int(arg) if kind == "fake" and arg else 12
        sequence = FakeSequence(n, spec)
        if progress is not None:
            progress.opened(sequence)
            progress.step("building the SLAM system")
        system = FakeSystem(fail_at=int(arg) if kind == "fail" else None)
        run = SequenceRunner(sequence, system, stride=stride, name=spec)
        made.append(run)
        systems.append(system)
        sequences.append(sequence)
        return run

    factory.made = made  # the runners, closed when their worker stops
    factory.systems = systems
    factory.sequences = sequences
    factory.per_frame = PER_FRAME
    return factory


class RecordingPublisher:
    """Keeps every update the worker publishes."""

    def __init__(self) -> None:
        self.updates = []

    def publish(self, update) -> None:
        self.updates.append(update)


@pytest.fixture
def recorder():
    return RecordingPublisher()
