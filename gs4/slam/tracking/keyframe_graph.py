"""The tracker's back end: keyframes, the frames attached to them, edges, loop closure, the
pose-graph solve and the background edge search.

Every tracked frame hangs on a keyframe (``T_world_frame = T_world_keyframe @
T_keyframe_frame``), so frames follow their keyframe when the pose graph corrects it. Each
new keyframe gets an odometry edge to the previous one (its tracking estimate) and is
registered to nearby earlier keyframes (by camera distance and viewing angle): a candidate
edge is kept when the registration finds enough correspondences (``info[5, 5] / (W * H)``
of Open3D's information matrix), moves the current estimate by no more than the drift
plausible over the path between the two keyframes and the rotation along it, and passes a
forward-backward check (a candidate that fails a test is registered once more, wide:
point-to-plane first); a candidate at least ``loop_min_keyframe_gap`` keyframes back is a
loop closure. The pose graph (Open3D ``PoseGraph`` + Levenberg-Marquardt
``global_optimization``; nodes hold ``T_world_keyframe``, an edge (source s, target t)
holds ``T_t_s``) is solved after every accepted loop closure and, once there are more than
``pose_graph_min_keyframes`` keyframes, after every new keyframe; a solve that does not
converge (non-finite or jumping poses) keeps the previous poses and says so.

The registrations of a new keyframe (its *edge search*) may run in a background thread
(``edge_search``): the next :meth:`KeyframeGraph.collect` waits for them and adds their
edges, so the graph is the one inline search builds, one frame later. :meth:`close` ends
the thread.

Between :meth:`begin` and :meth:`end` (one ``track`` or ``finish`` call of the tracker) the
graph notes which keyframes it moved, so that the call can report the corrections it applied
without comparing trajectories.
"""

from __future__ import annotations

import time
from collections.abc import KeysView
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gs4.camera import is_rigid
from gs4.slam.tracking.config import TrackerConfig
from gs4.slam.tracking.interface import Corrections, PoseUpdate
from gs4.slam.tracking.poses import orthonormalise, pose_change, view_distance
from gs4.slam.tracking.registration import Registrar, View

__all__ = ["Keyframe", "Edge", "KeyframeGraph"]


@dataclass(frozen=True)
class Keyframe:
    """A read-only copy of one keyframe."""

    frame_index: int
    T_world_camera: np.ndarray  # [4, 4]
    #: Length of the keyframe chain from the first keyframe to this one (metres).
    path_length: float
    view: View
    #: Rotation summed along that chain (degrees).
    turned_deg: float = 0.0


@dataclass(frozen=True)
class Edge:
    """A pose-graph edge between keyframe positions ``source`` and ``target`` (read only)."""

    source: int
    target: int
    T_target_source: np.ndarray  # [4, 4]
    information: np.ndarray  # [6, 6]
    #: A candidate edge (may be pruned by the solve) rather than the odometry chain.
    uncertain: bool


@dataclass
class _Node:
    frame_index: int
    T_world_camera: np.ndarray  # [4, 4]
    view: View
    path_length: float = 0.0  # metres along the keyframe chain from the first keyframe
    turned_deg: float = 0.0  # degrees turned along it
    #: Inlier fraction of the first frame registered to this keyframe (the noise level).
    reference_fitness: float | None = None
    #: Frames attached to this keyframe (itself included), by frame index.
    frames: list[int] = field(default_factory=list)


@dataclass
class _Record:
    keyframe: int  # position of the keyframe the frame hangs on
    T_keyframe_camera: np.ndarray  # [4, 4]


#: One candidate of a keyframe's edge search: (keyframe position, its view, its
#: T_world_camera [4, 4], the keyframe path length to it in metres and in degrees turned, whether it is a loop candidate).
_Candidate = tuple[int, View, np.ndarray, float, float, bool]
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


@dataclass
class _Changes:
    """What one tracker call moved: keyframe position -> its T_world_camera [4, 4] at the start."""

    start: dict[int, np.ndarray]
    num_keyframes: int  # keyframes that existed at the start
    current: int | None  # the frame being tracked (not yet tracked before the call)


class KeyframeGraph:
    """Keyframes and their frames, edges, loop closures and the pose graph of one sequence."""

    def __init__(self, config: TrackerConfig, registrar: Registrar) -> None:
        from open3d.pipelines import registration as o3reg

        self.config = config
        self._registrar = registrar
        self._o3reg = o3reg
        self._nodes: list[_Node] = []
        self._edges: list[Edge] = []
        self._records: dict[int, _Record] = {}
        self._loop_closures: list[tuple[int, int]] = []
        self._num_solves = 0
        self._pending: _EdgeSearch | None = None
        self._background = config.background_edge_search
        self._executor: ThreadPoolExecutor | None = None  # started on the first background search
        self._changes: _Changes | None = None
        self._closed = False

    # -- read-only views --------------------------------------------------------------
    def __len__(self) -> int:
        """The number of keyframes."""
        return len(self._nodes)

    @property
    def keyframes(self) -> tuple[Keyframe, ...]:
        """Every keyframe, oldest first (copies of their poses)."""
        return tuple(Keyframe(n.frame_index, n.T_world_camera.copy(), n.path_length, n.view, n.turned_deg) for n in self._nodes)

    @property
    def keyframe_indices(self) -> list[int]:
        return [n.frame_index for n in self._nodes]

    @property
    def edges(self) -> tuple[Edge, ...]:
        """Every edge, in the order added (odometry edge of a keyframe first, then its search's)."""
        return tuple(self._edges)

    @property
    def loop_closures(self) -> list[tuple[int, int]]:
        """Every accepted loop closure so far, (new keyframe, old keyframe) frame indices."""
        return list(self._loop_closures)

    @property
    def num_pose_graph_solves(self) -> int:
        """Pose-graph solves whose result was applied."""
        return self._num_solves

    @property
    def search_pending(self) -> bool:
        """Whether an edge search waits to be collected (running or done)."""
        return self._pending is not None

    @property
    def tracked_frames(self) -> KeysView[int]:
        """Indices of every tracked frame (lost ones included), in tracking order."""
        return self._records.keys()

    def has_frame(self, i: int) -> bool:
        return i in self._records

    def pose_of(self, i: int) -> np.ndarray:
        """T_world_camera [4, 4] of tracked frame ``i`` (a new array)."""
        rec = self._records[i]
        return self._nodes[rec.keyframe].T_world_camera @ rec.T_keyframe_camera

    def trajectory(self) -> dict[int, np.ndarray]:
        return {i: self.pose_of(i) for i in self._records}

    # -- what the front end uses ---------------------------------------------------------
    def node(self, pos: int) -> _Node:
        """The keyframe at position ``pos`` (-1: the latest), for reading inside the tracker."""
        return self._nodes[pos]

    def reference_fitness(self, pos: int, fitness: float) -> float:
        """The inlier fraction of the first frame registered to keyframe ``pos`` (``fitness`` when this is the first)."""
        node = self._nodes[pos]
        if node.reference_fitness is None:
            node.reference_fitness = fitness
        return node.reference_fitness

    def attach(self, i: int, pos: int, T_keyframe_camera: np.ndarray) -> None:
        """Hang frame ``i`` on keyframe ``pos`` at T_keyframe_camera [4, 4] (moving it if it hung elsewhere)."""
        old = self._records.get(i)
        if old is not None:
            self._nodes[old.keyframe].frames.remove(i)
        self._records[i] = _Record(pos, T_keyframe_camera)
        self._nodes[pos].frames.append(i)

    def start(self, i: int, T_world_camera: np.ndarray, view: View) -> None:
        """The first keyframe: frame ``i`` at T_world_camera [4, 4]."""
        assert not self._nodes
        self._nodes.append(_Node(i, T_world_camera, view))
        self.attach(i, 0, np.eye(4))

    def add_keyframe(self, i: int, view: View, timings: dict) -> tuple[list[str], list[tuple[int, int]]]:
        """Make tracked frame ``i`` (its view) a keyframe: an odometry edge to the keyframe it hangs
        on, the previous keyframe's search collected, and its own search started (or run and
        collected when inline). Returns messages and the loop closures added."""
        cfg = self.config
        t0 = time.perf_counter()
        rec = self._records[i]
        prev_pos = rec.keyframe
        prev = self._nodes[prev_pos]
        T_prev_new = rec.T_keyframe_camera
        info = self._registrar.information(view, prev.view, T_prev_new)
        new_pos = len(self._nodes)
        T_world_new = prev.T_world_camera @ T_prev_new
        if self._changes is not None:  # the frame's pose at the start of the call, were it tracked before
            self._changes.start[new_pos] = self._changes.start.get(prev_pos, prev.T_world_camera) @ T_prev_new
        path = prev.path_length + float(np.linalg.norm(T_prev_new[:3, 3]))
        turned = prev.turned_deg + pose_change(np.eye(4), T_prev_new)[1]
        self._nodes.append(_Node(i, T_world_new, view, path_length=path, turned_deg=turned))
        self.attach(i, new_pos, np.eye(4))
        self._edges.append(Edge(new_pos, prev_pos, T_prev_new, info, False))
        timings["keyframe"] = timings.get("keyframe", 0.0) + time.perf_counter() - t0

        # The previous keyframe's search first: this one's candidates depend on its edges.
        messages, loops = self.collect(i, timings)
        candidates = [
            (p, self._nodes[p].view, self._nodes[p].T_world_camera, self._nodes[p].path_length, self._nodes[p].turned_deg,
             new_pos - p >= cfg.loop_min_keyframe_gap)
            for p in self._candidates(new_pos, prev_pos)
        ]
        if candidates and self._background:
            if self._closed:
                raise RuntimeError("KeyframeGraph: closed, no new edge search can start")
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gs4-edge-search")
            self._pending = _EdgeSearch(new_pos, i, self._executor.submit(self._search_edges, view, T_world_new, path, turned, candidates))
        else:
            self._pending = _EdgeSearch(new_pos, i, self._search_edges(view, T_world_new, path, turned, candidates) if candidates else None)
            msgs, lp = self.collect(i, timings)
            messages.extend(msgs)
            loops.extend(lp)
        return messages, loops

    def collect(self, i: int, timings: dict) -> tuple[list[str], list[tuple[int, int]]]:
        """Add the pending edge search's accepted edges (waiting for the background thread when
        it still runs) and solve the graph when that is due: after a loop closure, or after
        every keyframe beyond ``pose_graph_min_keyframes``. ``i`` is the frame being tracked
        (for messages). Returns messages and the loop closures added."""
        job = self._pending
        if job is None:
            return [], []
        self._pending = None
        accepted = self._accepted_edges(job, timings)
        loops = []
        for cand_pos, T, info, is_loop in accepted:
            self._edges.append(Edge(job.keyframe, cand_pos, T, info, True))
            if is_loop:
                loops.append((job.frame_index, self._nodes[cand_pos].frame_index))
        self._loop_closures.extend(loops)
        messages = []
        if loops:
            messages.append(f"keyframe of frame {job.frame_index}: loop closure with the keyframe(s) of frame(s) " + ", ".join(str(b) for _, b in loops))
        if loops or len(self._nodes) > self.config.pose_graph_min_keyframes:
            t0 = time.perf_counter()
            messages.append(self._solve(i))
            timings["pose_graph"] = timings.get("pose_graph", 0.0) + time.perf_counter() - t0
        return messages, loops

    def set_refined(self, T_world_cameras: dict[int, np.ndarray]) -> None:
        """Take checked refined poses (frame index -> T_world_camera [4, 4]): keyframes first
        (their frames follow them), then the other frames (relative to their keyframe)."""
        kf_pos = {n.frame_index: p for p, n in enumerate(self._nodes)}
        for i, T in T_world_cameras.items():
            if i in kf_pos:
                self._nodes[kf_pos[i]].T_world_camera = T
        for i, T in T_world_cameras.items():
            if i not in kf_pos:
                rec = self._records[i]
                rec.T_keyframe_camera = np.linalg.inv(self._nodes[rec.keyframe].T_world_camera) @ T

    def accept_solution(self, i: int, solved: list[np.ndarray]) -> str:
        """Apply a solved pose graph (one T_world_camera [4, 4] per keyframe) if it converged:
        every pose finite and rigid, none moved by more than ``pose_graph_max_correction_m``.
        Otherwise keep the previous poses. ``i`` is the frame being tracked; returns a message."""
        cfg = self.config
        if len(solved) != len(self._nodes):
            return f"frame {i}: pose graph returned {len(solved)} poses for {len(self._nodes)} keyframes; kept the previous poses"
        for p, T in enumerate(solved):
            if not is_rigid(T, tol=1e-2):
                return f"frame {i}: pose graph did not converge (keyframe {self._nodes[p].frame_index} got a non-finite or non-rigid pose); kept the previous poses"
            dt, _ = pose_change(self._nodes[p].T_world_camera, T)
            if dt > cfg.pose_graph_max_correction_m:
                return (
                    f"frame {i}: pose graph did not converge (keyframe {self._nodes[p].frame_index} would move "
                    f"{100 * dt:.1f} cm > {100 * cfg.pose_graph_max_correction_m:.0f} cm); kept the previous poses"
                )
        self._num_solves += 1
        moved = 0.0
        for p, (node, T) in enumerate(zip(self._nodes, solved)):
            T = orthonormalise(T)
            moved = max(moved, pose_change(node.T_world_camera, T)[0])
            if self._changes is not None:
                self._changes.start.setdefault(p, node.T_world_camera)
            node.T_world_camera = T
        return f"pose graph over {len(self._nodes)} keyframes / {len(self._edges)} edges (largest move {100 * moved:.2f} cm)"

    # -- the corrections of one call -------------------------------------------------------
    def begin(self, current: int | None) -> None:
        """Start noting what moves; ``current`` is the frame the call tracks (None: finish)."""
        self._changes = _Changes({}, len(self._nodes), current)

    def end(self) -> Corrections:
        """Stop noting; the keyframes moved since :meth:`begin` by more than the report
        thresholds, and the rigid update of every frame tracked before it that moved."""
        changes, self._changes = self._changes, None
        assert changes is not None, "KeyframeGraph.end without begin"
        cfg = self.config
        corrected, sizes, updates = {}, {}, []
        for pos in sorted(changes.start):
            node, T_start = self._nodes[pos], changes.start[pos]
            if pos < changes.num_keyframes:
                dt, dr = pose_change(T_start, node.T_world_camera)
                if dt > cfg.correction_report_m or dr > cfg.correction_report_deg:
                    corrected[node.frame_index] = node.T_world_camera.copy()
                    sizes[node.frame_index] = (dt, dr)
            frames = [f for f in node.frames if f != changes.current]
            if frames and not np.array_equal(node.T_world_camera, T_start):
                updates.append(PoseUpdate(np.asarray(frames, dtype=np.int64), node.T_world_camera @ np.linalg.inv(T_start)))
        return Corrections(corrected, sizes, tuple(updates))

    def discard_changes(self) -> None:
        """Stop noting without reporting (a call that returns a lost frame)."""
        self._changes = None

    # -- shutdown ------------------------------------------------------------------------
    def close(self) -> None:
        """Wait for a running edge search to end, drop its result and stop the thread. Idempotent."""
        self._closed = True
        self._pending = None
        executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)

    # -- internals -----------------------------------------------------------------------
    def _accepted_edges(self, job: _EdgeSearch, timings: dict) -> list[_Accepted]:
        if isinstance(job.result, Future):
            t0 = time.perf_counter()
            accepted, seconds = job.result.result()
            timings["loop_closure_wait"] = timings.get("loop_closure_wait", 0.0) + time.perf_counter() - t0
            timings["loop_closure_background"] = timings.get("loop_closure_background", 0.0) + seconds
            return accepted
        if job.result is not None:
            accepted, seconds = job.result
            timings["loop_closure"] = timings.get("loop_closure", 0.0) + seconds
            return accepted
        return []  # no candidates

    def _candidates(self, new_pos: int, prev_pos: int) -> list[int]:
        """Keyframe positions to register the new keyframe to: the ``local_edges`` best recent
        ones and the ``loop_max_candidates`` best old ones (by distance and angle) that its
        predecessors are not linked to already."""
        cfg = self.config
        new = self._nodes[new_pos].T_world_camera
        local, loop = [], []
        for p, node in enumerate(self._nodes[:new_pos]):
            if p == prev_pos:
                continue
            d, ang = view_distance(node.T_world_camera, new)
            if d > cfg.loop_search_radius_m or ang > cfg.loop_max_angle_deg:
                continue
            # Rank by a mix of distance and angle (1 m ~ 45 degrees).
            score = d / cfg.loop_search_radius_m + ang / cfg.loop_max_angle_deg
            (loop if new_pos - p >= cfg.loop_min_keyframe_gap else local).append((score, p))
        local.sort()
        loop.sort()
        loop = loop[: cfg.loop_max_candidates]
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

    def _search_edges(self, view: View, T_world_new: np.ndarray, path: float, turned: float, candidates: list[_Candidate]) -> tuple[list[_Accepted], float]:
        """Register a new keyframe (its view, T_world_camera [4, 4], keyframe path length in
        metres and degrees) to candidate keyframes; the edges that pass every test, and the seconds taken.

        Runs in the background thread: it reads only its arguments and fixed settings, and
        changes no graph state.
        """
        t0 = time.perf_counter()
        cfg = self.config
        attempts = ("keyframe", "wide") if cfg.edge_wide_retry and cfg.method != "point_to_plane" else ("keyframe",)
        accepted: list[_Accepted] = []
        for cand_pos, cand_view, T_world_cand, cand_path, cand_turned, is_loop in candidates:
            T_init = np.linalg.inv(T_world_cand) @ T_world_new
            # A relocalised keyframe continues the chain of the keyframe it was found against, so
            # the candidate's chain may run longer than the new keyframe's.
            metres, degrees = abs(path - cand_path), abs(turned - cand_turned)
            max_m = cfg.loop_max_correction_m + cfg.loop_correction_per_m * metres + cfg.loop_correction_m_per_deg * degrees
            max_deg = cfg.loop_max_correction_deg + cfg.loop_correction_deg_per_m * metres + cfg.loop_correction_deg_per_deg * degrees
            for levels in attempts:
                edge = self._verified_edge(view, cand_view, T_init, levels, max_m, max_deg)
                if edge is not None:
                    accepted.append((cand_pos, edge[0], edge[1], is_loop))
                    break
        return accepted, time.perf_counter() - t0

    def _verified_edge(self, view: View, cand_view: View, T_init: np.ndarray, levels: Literal["keyframe", "wide"], max_m: float,
                       max_deg: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Register ``view`` onto ``cand_view`` from T_init [4, 4] (``keyframe`` or ``wide``
        registration); the edge (T_cand_view [4, 4], information [6, 6]) when the result passes
        the inlier test, moves the estimate by at most max_m metres / max_deg degrees, overlaps
        enough and passes the forward-backward check, else None."""
        reg_ = self._registrar
        reg = reg_.register(view, cand_view, T_init, levels)
        if not reg.ok:
            return None
        ddt, ddr = pose_change(T_init, reg.T_target_source)
        if ddt > max_m or ddr > max_deg:
            return None
        info = reg_.information(view, cand_view, reg.T_target_source)
        if reg_.overlap(view, info) < self.config.edge_min_overlap or not reg_.consistent_backwards(view, cand_view, reg.T_target_source):
            return None
        return reg.T_target_source, info

    def _solve(self, i: int) -> str:
        """Solve the keyframe pose graph and apply it when it converged; returns a message."""
        cfg = self.config
        reg = self._o3reg
        graph = reg.PoseGraph()
        for node in self._nodes:
            graph.nodes.append(reg.PoseGraphNode(node.T_world_camera))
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
        return self.accept_solution(i, [np.asarray(n.pose, dtype=np.float64) for n in graph.nodes])
