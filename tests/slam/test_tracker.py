"""Tracker tests on real ICL frames: accuracy against the reference, loop closure on a
revisit, the corrections reported, failure reporting, refined poses fed back and the
shutdown of the background edge search."""

from __future__ import annotations

import dataclasses
import os
import threading

import numpy as np
import pytest
import torch

from gs4.camera import se3_exp
from gs4.data import open_sequence
from gs4.data.frame import Frame, resize_frame
from gs4.errors import ConfigError, TrackingError
from gs4.metrics import ate_rmse
from gs4.slam.tracking import Corrections, GroundTruthTracker, Open3DTracker, TrackerConfig, make_tracker, pose_change
from gs4.slam.tracking.registration import Registrar, Registration, View, halvings, shrink

W, H = 160, 120


@pytest.fixture(scope="module")
def icl_frames(shared_data):
    seq = open_sequence(shared_data / "icl_livingroom1_micro", width=W, height=H)
    return [seq[i] for i in range(30)]


def _walk(frames: list) -> list:
    """The frames out and back again (new indices), so that the way back closes loops."""
    return frames + [dataclasses.replace(f, index=len(frames) + k) for k, f in enumerate(reversed(frames))]


def _ate_cm(tracker, frames) -> float:
    traj = tracker.trajectory()
    idx = sorted(traj)
    est = np.stack([traj[i] for i in idx])
    ref = np.stack([frames[i].T_world_camera for i in idx])
    return 100.0 * ate_rmse(est, ref)


def test_open3d_tracks_icl_stretch_close_to_reference(icl_frames):
    tracker = make_tracker(TrackerConfig())
    results = [tracker.track(f) for f in icl_frames]
    assert all(r.ok for r in results), [r.message for r in results if not r.ok]
    assert results[0].is_keyframe and results[0].frame_index == 0
    # The first pose is anchored to the first frame's reference pose.
    np.testing.assert_allclose(results[0].T_world_camera, icl_frames[0].T_world_camera, atol=1e-6)
    kfs = tracker.keyframe_indices
    assert kfs[0] == 0 and 2 <= len(kfs) < len(icl_frames)
    assert [r.frame_index for r in results if r.is_keyframe] == kfs
    assert sorted(tracker.trajectory()) == list(range(len(icl_frames)))
    # A sane bound for 30 frames at 160x120 (the reference itself is good to ~1.5 cm);
    # a broken convention (inverse, wrong composition order) gives decimetres.
    assert _ate_cm(tracker, icl_frames) < 3.0
    # Reported poses equal the trajectory unless a later correction moved them.
    traj = tracker.trajectory()
    assert np.allclose(traj[len(icl_frames) - 1], results[-1].T_world_camera)


def test_open3d_is_not_worse_than_holding_still(icl_frames):
    """The walk moves the camera: the identity trajectory must be far worse than tracking."""
    tracker = make_tracker(TrackerConfig())
    for f in icl_frames:
        tracker.track(f)
    still = np.stack([icl_frames[0].T_world_camera] * len(icl_frames))
    ref = np.stack([f.T_world_camera for f in icl_frames])
    assert _ate_cm(tracker, icl_frames) < 0.5 * 100 * ate_rmse(still, ref)


def test_revisit_closes_a_loop_and_reports_corrections(icl_frames):
    """Walk 0..29 and back 29..0 (as new frames): returning keyframes close loops."""
    walk = _walk(icl_frames)
    tracker = make_tracker(TrackerConfig())
    results = []
    for f in walk:
        before = tracker.trajectory()
        results.append(tracker.track(f))
        _assert_updates_explain(results[-1].pose_updates, before, tracker.trajectory())
    assert all(r.ok for r in results), [r.message for r in results if not r.ok]
    assert any(r.pose_updates for r in results)
    loops = [lc for r in results for lc in r.loop_closures]
    # A keyframe of the way back closes a loop with one of the way out.
    assert any(new >= len(icl_frames) > old for new, old in loops), loops
    assert tracker.graph.num_pose_graph_solves >= 1
    assert not any("did not converge" in r.message or "failed" in r.message for r in results)
    # Every reported correction is a keyframe pose, equal to the tracker's current estimate
    # unless a later solve moved it again.
    for r in results:
        for i, T in r.corrections.items():
            assert i in tracker.keyframe_indices
            assert T.shape == (4, 4) and np.isfinite(T).all()
            dt, dr = r.correction_sizes[i]
            assert dt >= 0 and dr >= 0
    # The return path ends where the walk started: frame 59 is frame 0's image.
    traj = tracker.trajectory()
    dt, dr = pose_change(traj[0], traj[len(walk) - 1])
    assert dt < 0.02 and dr < 1.0
    ref = {i: f.T_world_camera for i, f in enumerate(walk)}
    est = np.stack([traj[i] for i in sorted(traj)])
    assert 100 * ate_rmse(est, np.stack([ref[i] for i in sorted(traj)])) < 3.0


def _assert_updates_explain(updates, before: dict, after: dict) -> None:
    """The pose updates of one call turn the trajectory ``before`` it into the one ``after``
    it: each updated frame by its T_delta, every other earlier frame unchanged."""
    seen = set()
    for u in updates:
        assert u.frames.dtype == np.int64 and not seen & set(u.frames.tolist())
        seen |= set(u.frames.tolist())
        for i in u.frames.tolist():
            np.testing.assert_allclose(after[i], u.T_delta @ before[i], atol=1e-9)
    for i, T in before.items():
        if i not in seen:
            np.testing.assert_array_equal(after[i], T)


def test_loop_candidates_already_linked_to_recent_keyframes_are_skipped(icl_frames):
    """With loop_skip_linked = 3 no loop edge joins a keyframe to a keyframe that one of its 3
    predecessors already had an edge with (when the edge was added); with 0 such edges exist on
    the revisit walk. Both close the loop and stay accurate."""
    walk = _walk(icl_frames)
    cfg = TrackerConfig()
    assert cfg.loop_skip_linked == 3
    redundant = {}
    for skip in (0, 3):
        tracker = make_tracker(dataclasses.replace(cfg, loop_skip_linked=skip))
        results = [tracker.track(f) for f in walk]
        tracker.finish()
        assert all(r.ok for r in results)
        assert any(new >= len(icl_frames) > old for r in results for new, old in r.loop_closures)
        assert _ate_cm(tracker, walk) < 3.0
        count = 0
        edges = tracker.graph.edges
        for k, e in enumerate(edges):
            if e.source - e.target < cfg.loop_min_keyframe_gap:
                continue
            recent = set(range(e.source - 3, e.source))
            count += any({a.source, a.target} & recent and e.target in (a.source, a.target) for a in edges[:k])
        redundant[skip] = count
    assert redundant[3] == 0 and redundant[0] > 0, redundant


class ScriptedRegistrar(Registrar):
    """Open3D's registration replaced by the ground-truth relative pose, with a fixed error
    (1 mm, 0.1 degree) on hops of up to 10 frames, so that odometry drifts and loop edges are
    exact. Real Open3D registration is not bitwise repeatable between runs (a borderline
    keyframe or edge decision can flip), so tests of the tracker's own bookkeeping use this."""

    DRIFT = se3_exp(torch.tensor([0.001, 0.0, 0.0005, 0.0, 0.00175, 0.0], dtype=torch.float64)).numpy()

    def __init__(self, config: TrackerConfig, frames: list, fail: frozenset[int] = frozenset()) -> None:
        super().__init__(config)
        self.gt = {f.index: np.asarray(f.T_world_camera, dtype=np.float64) for f in frames}
        self.fail = fail  # frames that register only to the previous frame

    def register(self, source, target, T_init, levels):
        i, j = source.frame_index, target.frame_index
        if i in self.fail and j != i - 1:
            return Registration(np.eye(4), 0.0, False, "scripted failure")
        T = np.linalg.inv(self.gt[j]) @ self.gt[i]
        return Registration(T @ self.DRIFT if abs(i - j) <= 10 else T, 0.9, True, "")


def _scripted(frames: list, fail: frozenset[int] = frozenset(), **overrides) -> Open3DTracker:
    cfg = TrackerConfig(**overrides)
    return Open3DTracker(cfg, registrar=ScriptedRegistrar(cfg, frames, fail))


def _edge_search_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("gs4-edge-search")]


def test_wide_registration_converges_from_a_drifted_guess(icl_frames):
    """The retry of a failed candidate edge (``wide``: point-to-plane, then hybrid from its
    result): from a guess 10 cm and 5 degrees off (the drift a loop candidate's guess may
    carry) pairs of views 8 frames apart land within 1 cm and 0.5 degree of the reference,
    where the hybrid registration alone, whose intensity term has the narrower basin, ends
    farther off on average."""
    registrar = Registrar(TrackerConfig())
    off = se3_exp(torch.tensor([0.06, -0.05, 0.06, 0.05, -0.06, 0.04], dtype=torch.float64)).numpy()
    views = [View.of(f.index, f.rgb, np.nan_to_num(f.depth).astype(np.float32), 1.0, f.K, True) for f in icl_frames]
    errors = {"wide": [], "keyframe": []}
    for a in range(0, 20, 4):
        b = a + 8
        T_true = np.linalg.inv(icl_frames[a].T_world_camera) @ icl_frames[b].T_world_camera
        for levels in errors:
            reg = registrar.register(views[b], views[a], T_true @ off, levels)
            errors[levels].append(pose_change(T_true, reg.T_target_source) if reg.ok else (np.inf, np.inf))
    wide = np.array(errors["wide"])
    assert (wide[:, 0] < 0.01).all() and (wide[:, 1] < 0.5).all(), wide
    assert np.mean([e[0] for e in errors["keyframe"]]) > 2 * wide[:, 0].mean(), errors


class _TurningRegistrar(ScriptedRegistrar):
    """The scripted registration with 2 mm and 0.4 degree of drift per hop, and an overlap test
    that always passes (the poses of these frames are made up, so Open3D's would not)."""

    DRIFT = se3_exp(torch.tensor([0.002, 0.0, 0.001, 0.0, 0.007, 0.0], dtype=torch.float64)).numpy()

    def information(self, source, target, T_target_source):
        return np.eye(6) * source.num_pixels


def test_loop_edges_allow_for_the_drift_of_a_camera_turning_in_place(icl_frames):
    """A camera that turns in place gathers drift with almost no path length. Its loop edges on
    the way back correct about 2 degrees, beyond the path-based allowance (1 degree + 1 degree
    per metre), and are accepted through the allowance per degree turned; without that
    allowance they are refused and the drift stays."""
    walk = _walk(icl_frames)
    turn = len(icl_frames) - 1

    def turned(k: int) -> np.ndarray:  # 4 degrees per frame about the vertical axis, out and back
        angle = np.radians(4.0 * (k if k <= turn else 2 * turn + 1 - k))
        T = np.eye(4)
        T[:3, :3] = [[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]]
        T[:3, 3] = [0.5, 1.2, -0.3]
        return T

    frames = [dataclasses.replace(f, T_world_camera=turned(k)) for k, f in enumerate(walk)]
    worst = {}
    for per_deg in (TrackerConfig().loop_correction_deg_per_deg, 1e-9):
        cfg = TrackerConfig(loop_correction_deg_per_deg=per_deg, edge_search="inline")
        tracker = Open3DTracker(cfg, registrar=_TurningRegistrar(cfg, frames))
        results = [tracker.track(f) for f in frames]
        tracker.finish()
        assert all(r.ok for r in results)
        loops = [(new, old) for r in results for new, old in r.loop_closures]
        traj = tracker.trajectory()
        worst[per_deg] = max(pose_change(frames[i].T_world_camera, T)[1] for i, T in traj.items())
        if per_deg == 1e-9:
            assert not loops
        else:
            assert any(new > turn >= old for new, old in loops), loops
    assert worst[TrackerConfig().loop_correction_deg_per_deg] < 0.5 * worst[1e-9], worst


class _NarrowRegistrar(ScriptedRegistrar):
    """The scripted registration, except that a ``keyframe`` registration across more than
    10 frames (a loop candidate) converges only from an exact start (the forward-backward
    check's): from a drifted guess only the wide retry finds the pose."""

    def register(self, source, target, T_init, levels):
        i, j = source.frame_index, target.frame_index
        exact = np.allclose(T_init, np.linalg.inv(self.gt[j]) @ self.gt[i], atol=1e-9)
        if abs(i - j) > 10 and levels == "keyframe" and not exact:
            return Registration(np.eye(4), 0.0, False, "scripted: outside the basin")
        return super().register(source, target, T_init, levels)


def test_a_candidate_edge_that_fails_is_retried_wide(icl_frames):
    """A loop candidate whose registration fails is registered again with the wide retry and
    kept when that passes every test; with the retry off, the revisit closes no loop."""
    walk = _walk(icl_frames)
    loops = {}
    for retry in (True, False):
        cfg = TrackerConfig(edge_wide_retry=retry, edge_search="inline")
        tracker = Open3DTracker(cfg, registrar=_NarrowRegistrar(cfg, walk))
        results = [tracker.track(f) for f in walk]
        tracker.finish()
        assert all(r.ok for r in results)
        loops[retry] = [(new, old) for r in results for new, old in r.loop_closures]
    assert any(new >= len(icl_frames) > old for new, old in loops[True]), loops
    assert not loops[False], loops


def test_background_edge_search_adds_the_same_edges_one_frame_later(icl_frames):
    """edge_search = background registers each keyframe to its candidates in a thread; the
    next track call adds the edges, so the graph and trajectory are the ones inline search
    builds, and the loop closures are reported by the frame after the keyframe that found
    them (the last keyframe's by finish)."""
    walk = _walk(icl_frames)
    runs = {}
    for mode in ("inline", "background"):
        tracker = _scripted(walk, edge_search=mode)
        results = [tracker.track(f) for f in walk]
        tracker.finish()
        assert all(r.ok for r in results), [r.message for r in results if not r.ok]
        runs[mode] = (tracker, results)
    (inline, r_in), (bg, r_bg) = runs["inline"], runs["background"]
    assert inline.keyframe_indices == bg.keyframe_indices
    assert [(e.source, e.target, e.uncertain) for e in bg.graph.edges] == [(e.source, e.target, e.uncertain) for e in inline.graph.edges]
    assert bg.graph.loop_closures == inline.graph.loop_closures and len(bg.graph.loop_closures) >= 2
    assert bg.graph.num_pose_graph_solves == inline.graph.num_pose_graph_solves
    t_in, t_bg = inline.trajectory(), bg.trajectory()
    for i in t_in:
        np.testing.assert_allclose(t_bg[i], t_in[i], atol=1e-6)  # Open3D's parallel sums are not bitwise repeatable
    assert all(new == r.frame_index for r in r_in for new, _ in r.loop_closures)
    late = [(r.frame_index, new) for r in r_bg for new, _ in r.loop_closures]
    assert late and all(i == new + 1 for i, new in late), late
    assert any("loop_closure_background" in r.timings for r in r_bg) and not any("loop_closure" in r.timings for r in r_bg)
    # The loop closures correct the scripted drift.
    dead_reckoning = _scripted(walk, loop_max_candidates=0, local_edges=0)
    assert all(dead_reckoning.track(f).ok for f in walk)
    assert _ate_cm(bg, walk) < 0.5 * _ate_cm(dead_reckoning, walk)
    bg.close()


def test_background_edge_search_on_real_registration_tracks_as_inline_does(icl_frames):
    """The same with Open3D's registration: the two modes agree to within registration noise."""
    walk = _walk(icl_frames)
    runs = {}
    for mode in ("inline", "background"):
        tracker = make_tracker(TrackerConfig(edge_search=mode))
        results = [tracker.track(f) for f in walk]
        tracker.finish()
        assert all(r.ok for r in results), [r.message for r in results if not r.ok]
        runs[mode] = tracker
    inline, bg = runs["inline"], runs["background"]
    assert bg.graph.loop_closures and abs(len(bg.graph.loop_closures) - len(inline.graph.loop_closures)) <= 2
    assert abs(len(bg.keyframe_indices) - len(inline.keyframe_indices)) <= 2
    assert _ate_cm(bg, walk) < 2.0 and abs(_ate_cm(bg, walk) - _ate_cm(inline, walk)) < 0.3


def test_a_promoted_keyframe_and_its_corrections_are_reported(icl_frames):
    """A frame that does not register to its keyframe makes the previous frame a keyframe; the
    corrections its call applies (an inline search and a solve after every keyframe) are
    reported for every earlier frame, the promoted one included."""
    walk = _walk(icl_frames)
    plain = _scripted(walk, edge_search="inline")
    for f in walk:
        assert plain.track(f).ok
    kfs = set(plain.keyframe_indices)
    bad = next(i for i in range(35, len(walk)) if i not in kfs and i - 1 not in kfs)
    tracker = _scripted(walk, fail=frozenset({bad}), edge_search="inline", pose_graph_min_keyframes=0)
    for f in walk:
        before = tracker.trajectory()
        r = tracker.track(f)
        assert r.ok, r.message
        _assert_updates_explain(r.pose_updates, before, tracker.trajectory())
        if f.index == bad:
            promoted = r
    assert "after promoting the previous frame" in promoted.message and bad - 1 in tracker.keyframe_indices
    assert any(bad - 1 in u.frames for u in promoted.pose_updates)
    assert bad - 1 not in promoted.corrections  # not a keyframe when the call began


def test_auto_edge_search_runs_in_the_background_from_two_cores(monkeypatch):
    for cores, background in ((1, False), (2, True), (16, True)):
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid, n=cores: set(range(n)))
        assert TrackerConfig().background_edge_search is background
        assert TrackerConfig(edge_search="inline").background_edge_search is False
        assert TrackerConfig(edge_search="background").background_edge_search is True


def test_finish_adds_the_last_keyframes_background_search(icl_frames):
    """A sequence that ends on a keyframe whose loop closure is still being searched: finish()
    waits for it, adds the loop closure, solves the graph and reports what it moved."""
    walk = _walk(icl_frames)
    inline = _scripted(walk, edge_search="inline")
    last_loop = max(new for f in walk for new, _ in inline.track(f).loop_closures)
    tracker = _scripted(walk, edge_search="background")
    for f in walk[: last_loop + 1]:
        assert tracker.track(f).ok
    assert tracker.keyframe_indices[-1] == last_loop
    assert all(new != last_loop for new, _ in tracker.graph.loop_closures)
    solves = tracker.graph.num_pose_graph_solves
    before = tracker.trajectory()
    done = tracker.finish()
    assert any(new == last_loop for new, _ in tracker.graph.loop_closures)
    assert tracker.graph.num_pose_graph_solves == solves + 1
    assert done.corrections and set(done.corrections) <= set(tracker.keyframe_indices)
    assert set(done.correction_sizes) == set(done.corrections)
    traj = tracker.trajectory()
    for i, T in done.corrections.items():
        np.testing.assert_array_equal(T, traj[i])
    _assert_updates_explain(done.pose_updates, before, traj)
    moved = {i for u in done.pose_updates for i in u.frames.tolist()}
    assert set(done.corrections) <= moved and moved - set(tracker.keyframe_indices)  # non-keyframes follow theirs
    assert tracker.finish() == Corrections()
    tracker.close()


def test_close_ends_the_edge_search_thread_even_while_a_search_runs(icl_frames):
    """close() joins the background thread at once (a running search is waited for and its
    result dropped), is idempotent, and a closed tracker refuses frames."""
    assert not _edge_search_threads()
    walk = _walk(icl_frames)
    tracker = make_tracker(TrackerConfig(edge_search="background"))
    for f in walk:
        assert tracker.track(f).ok
        if tracker.graph.search_pending:
            break
    assert tracker.graph.search_pending and len(_edge_search_threads()) == 1
    tracker.close()
    assert not _edge_search_threads() and not tracker.graph.search_pending
    tracker.close()
    with pytest.raises(TrackingError, match="closed"):
        tracker.track(walk[-1])
    with make_tracker(TrackerConfig(edge_search="background")) as other:
        for f in walk[:20]:
            other.track(f)
        assert _edge_search_threads()
    assert not _edge_search_threads()


def test_system_reset_and_close_end_the_trackers_thread(shared_data, icl_frames):
    """SLAMSystem.reset() closes the tracker it replaces (so repeated viewer resets leave no
    edge-search thread or search behind) and close() closes the current one."""
    from gs4.slam.config import load_system_config
    from gs4.slam.system import SLAMSystem

    cfg = load_system_config(None, {"predictor.kind": "backprojection", "tracker.edge_search": "background", "optimiser.iterations": 0,
                                    "eval.live": False, "data.width": W, "data.height": H})
    seq = open_sequence(shared_data / "icl_livingroom1_micro", width=W, height=H)
    system = SLAMSystem(cfg, K=seq.K, width=W, height=H, class_names=seq.class_names)
    for _ in range(3):
        old = system.tracker
        for f in icl_frames:
            system.step(f)
        assert len(_edge_search_threads()) == 1
        system.reset()
        assert not _edge_search_threads() and not old.graph.search_pending
        assert system.tracker is not old and system.trajectory() == {}
    for f in icl_frames:
        system.step(f)
    system.close()
    assert not _edge_search_threads()


def test_forward_backward_check_keeps_a_right_edge_and_drops_a_wrong_one(icl_frames):
    """A candidate edge is kept only when registering back from its inverse lands on it."""
    tracker = make_tracker(TrackerConfig())
    for f in icl_frames[:20]:
        assert tracker.track(f).ok
    keyframes = tracker.graph.keyframes
    assert len(keyframes) >= 2
    old, new = keyframes[0], keyframes[-1]
    T_init = np.linalg.inv(old.T_world_camera) @ new.T_world_camera
    registrar = Registrar(tracker.config)
    reg = registrar.register(new.view, old.view, T_init, "keyframe")
    assert reg.ok
    assert registrar.consistent_backwards(new.view, old.view, reg.T_target_source)
    # The same edge 3 cm and 2 degrees off (what a wrong local minimum gives): registering
    # back converges to the right pose, so the two directions disagree.
    wrong = reg.T_target_source @ se3_exp(torch.tensor([0.03, -0.01, 0.0, 0.0, 0.035, 0.0], dtype=torch.float64)).numpy()
    assert not registrar.consistent_backwards(new.view, old.view, wrong)
    # Switched off, nothing is checked.
    off = Registrar(dataclasses.replace(tracker.config, edge_max_fb_error_m=0.0, edge_max_fb_error_deg=0.0))
    assert off.consistent_backwards(new.view, old.view, wrong)
    tracker.close()


def test_frame_without_depth_is_reported_and_tracking_recovers(icl_frames):
    tracker = make_tracker(TrackerConfig())
    for f in icl_frames[:5]:
        assert tracker.track(f).ok
    before = tracker.trajectory()
    empty = dataclasses.replace(icl_frames[5], depth=np.zeros_like(icl_frames[5].depth))
    r = tracker.track(empty)
    assert not r.ok and not r.is_keyframe
    assert "frame 5" in r.message and "valid depth" in r.message
    assert np.isfinite(r.T_world_camera).all()
    after = tracker.trajectory()
    for i, T in before.items():
        np.testing.assert_array_equal(after[i], T)
    # The next frame with depth is tracked again.
    r6 = tracker.track(icl_frames[6])
    assert r6.ok, r6.message
    assert pose_change(r6.T_world_camera, icl_frames[6].T_world_camera)[0] < 0.03


def test_nan_depth_counts_as_missing(icl_frames):
    tracker = make_tracker(TrackerConfig())
    tracker.track(icl_frames[0])
    r = tracker.track(dataclasses.replace(icl_frames[1], depth=np.full_like(icl_frames[1].depth, np.nan)))
    assert not r.ok and "frame 1" in r.message


def test_nan_refined_pose_is_refused_and_changes_nothing(icl_frames):
    tracker = make_tracker(TrackerConfig())
    for f in icl_frames[:4]:
        tracker.track(f)
    before = tracker.trajectory()
    good = before[2].copy()
    bad = np.full((4, 4), np.nan)
    with pytest.raises(TrackingError, match="frame 3"):
        tracker.apply_refined_poses({2: good, 3: bad})
    with pytest.raises(TrackingError, match="frame 99"):
        tracker.apply_refined_poses({99: good})
    skewed = good.copy()
    skewed[:3, :3] *= 1.5
    with pytest.raises(TrackingError, match="frame 2"):
        tracker.apply_refined_poses({2: skewed})
    after = tracker.trajectory()
    for i, T in before.items():
        np.testing.assert_array_equal(after[i], T)


def test_refined_poses_are_taken_and_keyframe_followers_move(icl_frames):
    tracker = make_tracker(TrackerConfig(keyframe_max_gap=3))
    for f in icl_frames[:8]:
        tracker.track(f)
    kfs = tracker.keyframe_indices
    assert len(kfs) >= 2
    kf = kfs[1]
    follower = kf + 1
    assert follower not in kfs
    traj = tracker.trajectory()
    shift = np.eye(4)
    shift[:3, 3] = [0.01, -0.02, 0.005]
    tracker.apply_refined_poses({kf: shift @ traj[kf]})
    new = tracker.trajectory()
    np.testing.assert_allclose(new[kf], shift @ traj[kf], atol=1e-9)
    # The non-keyframe attached to it follows rigidly.
    np.testing.assert_allclose(new[follower], shift @ traj[follower], atol=1e-9)
    np.testing.assert_array_equal(new[0], traj[0])
    # A refined non-keyframe pose is taken as is.
    target = shift @ traj[follower]
    target[:3, 3] += 0.003
    tracker.apply_refined_poses({follower: target})
    np.testing.assert_allclose(tracker.trajectory()[follower], target, atol=1e-9)


def test_pose_graph_that_does_not_converge_keeps_previous_poses(icl_frames):
    tracker = make_tracker(TrackerConfig(keyframe_max_gap=3))
    assert isinstance(tracker, Open3DTracker)
    for f in icl_frames[:10]:
        tracker.track(f)
    before = tracker.trajectory()
    n = len(tracker.keyframe_indices)
    solved = [np.eye(4) for _ in range(n)]
    solved[1] = np.full((4, 4), np.nan)
    solves = tracker.graph.num_pose_graph_solves
    msg = tracker.graph.accept_solution(9, solved)
    assert "frame 9" in msg and "did not converge" in msg
    far = [tracker.trajectory()[i].copy() for i in tracker.keyframe_indices]
    far[-1][:3, 3] += 5.0
    assert "did not converge" in tracker.graph.accept_solution(9, far)
    assert "returned 1 poses" in tracker.graph.accept_solution(9, far[:1])
    assert tracker.graph.num_pose_graph_solves == solves
    after = tracker.trajectory()
    for i, T in before.items():
        np.testing.assert_array_equal(after[i], T)


def test_gt_tracker_returns_dataset_poses_and_reports_missing_ones(icl_frames):
    tracker = make_tracker(TrackerConfig(kind="gt"))
    assert isinstance(tracker, GroundTruthTracker)
    for f in icl_frames[:12]:
        r = tracker.track(f)
        assert r.ok
        np.testing.assert_array_equal(r.T_world_camera, f.T_world_camera)
    assert tracker.keyframe_indices[0] == 0 and len(tracker.keyframe_indices) >= 2
    r = tracker.track(dataclasses.replace(icl_frames[12], T_world_camera=None))
    assert not r.ok and "frame 12" in r.message
    np.testing.assert_array_equal(r.T_world_camera, icl_frames[11].T_world_camera)
    with pytest.raises(TrackingError, match="frame 3"):
        tracker.apply_refined_poses({3: np.full((4, 4), np.nan)})


def test_frames_must_come_once_and_with_one_camera(icl_frames):
    tracker = make_tracker(TrackerConfig())
    tracker.track(icl_frames[0])
    with pytest.raises(TrackingError, match="frame 0"):
        tracker.track(icl_frames[0])
    K2 = icl_frames[1].K.copy()
    K2[0, 0] *= 1.1
    with pytest.raises(TrackingError, match="frame 1"):
        tracker.track(dataclasses.replace(icl_frames[1], K=K2))


@pytest.mark.parametrize(
    "overrides, key",
    [({"keyframe_translation_m": -0.1}, "keyframe_translation_m"), ({"min_fitness": 1.5}, "min_fitness"), ({"iterations": ()}, "iterations"),
     ({"edge_max_fb_error_deg": -1.0}, "edge_max_fb_error_deg"), ({"loop_correction_deg_per_deg": 0.0}, "loop_correction_deg_per_deg"),
     ({"keyframe_refine_iterations": (5, 0)}, "keyframe_refine_iterations"), ({"intensity_blur_sigma": -0.5}, "intensity_blur_sigma")],
)
def test_bad_config_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key):
        make_tracker(TrackerConfig(**overrides))


def test_open3d_tracks_a_small_synthetic_sequence_against_ground_truth():
    seq = open_sequence("synthetic:seed=7,frames=12", width=W, height=H)
    frames = [seq[i] for i in range(len(seq))]
    tracker = make_tracker(TrackerConfig())
    results = [tracker.track(f) for f in frames]
    assert all(r.ok for r in results), [r.message for r in results if not r.ok]
    # Ground truth is exact here; 12 frames of hand-held motion with Kinect-like depth noise.
    assert _ate_cm(tracker, frames) < 1.5


def test_frame_with_little_usable_depth_is_judged_on_its_usable_pixels(icl_frames):
    """Most depth beyond range (a far wall): the inlier test looks at the usable pixels."""
    frames = icl_frames[:6]
    # Keep depth only in a band of rows: 15 % of the pixels usable, as when the rest is too far.
    band = np.zeros_like(frames[5].depth)
    band[60:78] = frames[5].depth[60:78]
    sparse = dataclasses.replace(frames[5], depth=band)
    full = make_tracker(TrackerConfig())
    T_full = [full.track(f) for f in frames][-1].T_world_camera
    results = {}
    for floor_only in (False, True):
        cfg = TrackerConfig(min_usable_fitness=1.0 if floor_only else TrackerConfig.min_usable_fitness, relocalise_candidates=0)
        tracker = make_tracker(cfg)
        for f in frames[:5]:
            assert tracker.track(f).ok
        results[floor_only] = tracker.track(sparse)
    r = results[False]
    assert r.ok, r.message
    assert r.fitness < TrackerConfig.min_fitness  # under the all-pixel threshold ...
    assert pose_change(r.T_world_camera, T_full)[0] < 0.02  # ... and where full depth puts it
    lost = results[True]
    assert not lost.ok and "usable pixels" in lost.message and "frame 5" in lost.message


def test_relocalises_after_a_loss_and_refuses_what_it_cannot_verify(icl_frames):
    """Walk 0..29, lose a frame, come back as frame 12's view: ORB + PnP finds the keyframe."""
    tracker = make_tracker(TrackerConfig())
    for f in icl_frames:
        assert tracker.track(f).ok
    n = len(icl_frames)
    blank = dataclasses.replace(icl_frames[-1], index=n, depth=np.zeros_like(icl_frames[-1].depth))
    assert not tracker.track(blank).ok
    # A textureless view after the loss: nothing confirms a pose, so it stays lost.
    grey = dataclasses.replace(icl_frames[12], index=n + 1, rgb=np.full_like(icl_frames[12].rgb, 0.5))
    r = tracker.track(grey)
    assert not r.ok and f"frame {n + 1}" in r.message and "relocalisation found no keyframe" in r.message
    before = tracker.trajectory()
    back = dataclasses.replace(icl_frames[12], index=n + 2)
    r = tracker.track(back)
    assert r.ok and r.is_keyframe, r.message
    assert "relocalised against keyframe" in r.message and "ORB matches explained" in r.message
    dt, dr = pose_change(r.T_world_camera, icl_frames[12].T_world_camera)
    assert dt < 0.02 and dr < 1.0, (dt, dr)
    # Tracking goes on from there with the ordinary frame-to-keyframe path.
    nxt = tracker.track(dataclasses.replace(icl_frames[13], index=n + 3))
    assert nxt.ok and "relocalised" not in nxt.message, nxt.message
    assert pose_change(nxt.T_world_camera, icl_frames[13].T_world_camera)[0] < 0.02
    # Poses of the frames before the loss were not disturbed beyond pose-graph corrections.
    after = tracker.trajectory()
    assert max(pose_change(before[i], after[i])[0] for i in range(n)) < 0.02


def test_lost_first_frame_does_not_force_relocalisation_later(icl_frames):
    tracker = make_tracker(TrackerConfig())
    blank = dataclasses.replace(icl_frames[0], depth=np.zeros_like(icl_frames[0].depth))
    assert not tracker.track(blank).ok
    assert tracker.track(icl_frames[1]).is_keyframe
    r = tracker.track(icl_frames[2])
    assert r.ok and "relocalis" not in r.message, r.message


def test_the_odometry_reads_smoothed_colour_and_orb_the_unsmoothed_image():
    """View.of with blur_sigma: the stored colour is the Gaussian-smoothed image (a bright
    pixel spreads into its neighbours with a Gaussian's falloff, the total kept), the grey
    image for ORB features is the frame's own; 0 stores the colour as given."""
    rgb = np.zeros((15, 15, 3), np.float32)
    rgb[7, 7] = 1.0
    depth = np.ones((15, 15), np.float32)
    K = np.array([[20.0, 0.0, 7.0], [0.0, 20.0, 7.0], [0.0, 0.0, 1.0]])
    plain = View.of(0, rgb, depth, 1.0, K, True)
    smooth = View.of(0, rgb, depth, 1.0, K, True, blur_sigma=1.0)
    assert plain.rgb[7, 7, 0] == 255 and plain.rgb[7, 8, 0] == 0
    np.testing.assert_array_equal(smooth.gray, plain.gray)
    g = np.exp(-0.5 * np.arange(-3, 4) ** 2)
    g /= g.sum()
    centre = smooth.rgb[7, 7, 0] / 255.0
    assert abs(centre - g[3] ** 2) < 0.01 and abs(smooth.rgb[7, 8, 0] / 255.0 - g[3] * g[4]) < 0.01
    assert abs(smooth.rgb[..., 0].sum() / 255.0 - 1.0) < 0.05


def test_frames_are_halved_as_the_datasets_resize_them():
    """shrink against resize_frame: a frame halved for registration is the frame read at the
    smaller size (colour area-averaged, depth nearest, K in the pixel-centre convention), odd
    sizes rounded up; a missing depth is never averaged into its neighbours."""
    rng = np.random.default_rng(0)
    h, w = 12, 16
    rgb = rng.random((h, w, 3), dtype=np.float32)
    depth = rng.uniform(0.5, 3.0, (h, w)).astype(np.float32)
    depth[::2, ::2][1, 2] = 0.0
    K = np.array([[20.0, 0.0, 7.5], [0.0, 21.0, 5.5], [0.0, 0.0, 1.0]])
    frame = Frame(rgb=rgb, depth=depth, K=K, index=0)
    small_rgb, small_depth, small_K = shrink(rgb, depth, K, 1)
    ref = resize_frame(frame, 8, 6)
    assert small_rgb.shape == (6, 8, 3) and small_depth.shape == (6, 8)
    np.testing.assert_allclose(small_rgb, ref.rgb, atol=1e-6)
    np.testing.assert_array_equal(small_depth, ref.depth)
    np.testing.assert_allclose(small_K, ref.K)
    np.testing.assert_allclose(small_rgb[0, 0], rgb[:2, :2].reshape(-1, 3).mean(0), atol=1e-6)
    assert small_depth[1, 2] == 0.0 and set(np.unique(small_depth)) <= set(np.unique(depth))
    np.testing.assert_allclose(small_K, [[10.0, 0.0, 3.5], [0.0, 10.5, 2.5], [0.0, 0.0, 1.0]])
    assert shrink(rgb[:11, :15], depth[:11, :15], K, 2)[1].shape == (3, 4)
    assert shrink(rgb, depth, K, 0)[0] is rgb
    assert [halvings(width, 320) for width in (320, 321, 640, 1280)] == [0, 1, 1, 2] and halvings(640, 0) == 0


def test_frames_wider_than_max_width_are_tracked_halved(shared_data, icl_frames):
    seq = open_sequence(shared_data / "icl_livingroom1_micro", width=2 * W, height=2 * H)
    frames = [seq[i] for i in range(len(icl_frames))]
    tracker = make_tracker(TrackerConfig(max_width=W))
    results = [tracker.track(f) for f in frames]
    assert all(r.ok for r in results), [r.message for r in results if not r.ok]
    assert tracker.graph.keyframes[0].view.depth_np.shape == (H, W)
    # As good as tracking the frames at that size (the bound of the 160x120 test above).
    assert _ate_cm(tracker, frames) < 3.0
