"""The real pipeline on tiny real data: ICL frames at 80x60, and the gs4 run CLI."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from plyfile import PlyData

from gs4.data import open_sequence
from gs4.slam.config import load_system_config
from gs4.slam.system import SLAMSystem, rows_of_frames
from tests.shared_data import shared_data_dir

W, H = 80, 60


def _system(**overrides):
    base = {"predictor.kind": "backprojection", "tracker.kind": "gt", "data.width": W, "data.height": H, "eval.every": 2}
    base.update(overrides)
    cfg = load_system_config(None, base)
    seq = open_sequence(shared_data_dir() / "icl_livingroom1_micro", width=W, height=H)
    return SLAMSystem(cfg, K=seq.K, width=seq.width, height=seq.height, class_names=seq.class_names), seq


def test_steps_grow_map_track_and_evaluate():
    system, seq = _system()
    results = [system.step(seq[i]) for i in range(6)]
    assert all(r.tracking_ok for r in results)
    assert results[0].added > 0 and results[0].num_gaussians == results[0].added
    counts = [r.num_gaussians for r in results]
    assert counts[-1] >= counts[0]
    # covisibility: later frames of a slow walk add far fewer Gaussians than the first
    assert max(r.added for r in results[1:]) < results[0].added
    ev = [r.eval for r in results if r.eval is not None]
    assert [e["frame"] for e in ev] == [0, 2, 4]
    assert all(np.isfinite(e["psnr"]) and e["psnr"] > 12 for e in ev)
    assert set(results[0].touched_frame_ids.tolist()) >= {0}
    traj = system.trajectory()
    np.testing.assert_allclose(traj[5], seq[5].T_world_camera, atol=0.02)


def _shipped_inference():
    from gs4.models import load_predictor

    return load_predictor(None).inference


def test_semantic_pass_size_overrides():
    """predictor.semantic_scale replaces the checkpoint's semantic_width; predictor.semantic_width sets it; not both."""
    from gs4.errors import ConfigError

    system, _ = _system(**{"predictor.kind": "learned"})
    assert system.predictor.inference.semantic_width == _shipped_inference().semantic_width
    system, _ = _system(**{"predictor.kind": "learned", "predictor.semantic_scale": 1.0})
    assert system.predictor.inference.semantic_width == 0 and system.predictor.semantic_factor(W) == 1.0
    system, _ = _system(**{"predictor.kind": "learned", "predictor.semantic_width": 40})
    assert system.predictor.semantic_factor(W) == 0.5
    with pytest.raises(ConfigError, match="not both"):
        _system(**{"predictor.semantic_scale": 0.5, "predictor.semantic_width": 40})


def test_min_class_fraction_override():
    """predictor.min_class_fraction: None keeps the checkpoint's, a value sets it, out of [0, 1) is an error."""
    from gs4.errors import ConfigError

    system, _ = _system(**{"predictor.kind": "learned", "predictor.min_class_fraction": None})
    assert system.predictor.inference.min_class_fraction == _shipped_inference().min_class_fraction
    system, _ = _system(**{"predictor.kind": "learned", "predictor.min_class_fraction": 0.0})
    assert system.predictor.inference.min_class_fraction == 0.0
    with pytest.raises(ConfigError, match="min_class_fraction"):
        _system(**{"predictor.min_class_fraction": 1.5})


def test_missing_depth_override():
    """predictor.missing_depth / far_depth_m: None keeps the checkpoint's, a value sets it, a bad one is an error
    naming the key."""
    from gs4.errors import ConfigError

    shipped = _shipped_inference()
    system, _ = _system(**{"predictor.kind": "learned", "predictor.missing_depth": None, "predictor.far_depth_m": None})
    assert (system.predictor.inference.missing_depth, system.predictor.inference.far_depth_m) == (shipped.missing_depth, shipped.far_depth_m)
    system, _ = _system(**{"predictor.kind": "learned", "predictor.missing_depth": "far", "predictor.far_depth_m": 5.0})
    assert (system.predictor.inference.missing_depth, system.predictor.inference.far_depth_m) == ("far", 5.0)
    for key, bad in (("predictor.missing_depth", "fill"), ("predictor.far_depth_m", -1.0)):
        with pytest.raises(ConfigError, match=key.split(".")[1]):
            _system(**{key: bad})


def test_far_stand_ins_render_but_are_not_reconstruction_geometry():
    """With missing_depth = far the cells without depth become Gaussians flagged as not
    measured: the snapshot says which, and the reconstruction metrics leave them out."""
    from gs4.slam.evaluation import evaluate_run

    overrides = {"predictor.kind": "learned", "predictor.missing_depth": "far", "optimiser.iterations": 0, "refine": False}
    cfg = load_system_config(None, {"tracker.kind": "gt", "data.width": W, "data.height": H, **overrides})
    seq = open_sequence("synthetic:seed=3,frames=6", width=W, height=H)
    system = SLAMSystem(cfg, K=seq.K, width=seq.width, height=seq.height, class_names=seq.class_names)
    for i in range(4):
        system.step(seq[i])
    snap = system.snapshot()
    far = ~snap.measured
    assert 0 < far.sum() < 0.2 * len(far)
    cam = (snap.means[far] - seq[0].T_world_camera[:3, 3]) @ seq[0].T_world_camera[:3, :3]
    assert np.all(cam[:, 2] > 7.0)  # far along the rays (8 m), the others are in the room
    ref = {i: seq[i].T_world_camera for i in range(4)}
    kept = evaluate_run(system, seq, list(range(4)), ref, every=2, samples=20_000)["reconstruction"]
    system.map.view().measured[:] = True  # as if they were geometry
    counted = evaluate_run(system, seq, list(range(4)), ref, every=2, samples=20_000)["reconstruction"]
    assert kept["accuracy"] < 0.6 * counted["accuracy"] and kept["completion"] == counted["completion"]


def test_snapshot_render_stage_switch_and_optimise_now():
    system, seq = _system(**{"optimiser.iterations": 0})
    for i in range(3):
        system.step(seq[i])
    snap = system.snapshot()
    n = system.num_gaussians
    assert snap.means.shape == (n, 3) and snap.covariances.shape == (n, 3, 3) and snap.labels.shape == (n,)
    assert np.all(np.linalg.eigvalsh(snap.covariances.astype(np.float64)) > -1e-9)
    part = system.snapshot(frame_ids=np.array([0]))
    assert 0 < len(part.means) <= n and np.all(part.frame_id == 0)
    view = system.render_view(seq[1].T_world_camera)
    assert view.rgb.shape == (H, W, 3) and view.alpha.mean() > 0.5
    system.stage = 4
    r = system.step(seq[3])
    assert r.added < 100  # stage 4 tokens are 32 px: at most 3x2 here
    with pytest.raises(Exception, match="stage"):
        system.stage = 5
    before = system.snapshot().means.copy()
    rep = system.optimise_now(2)
    assert rep.iterations == 2 and len(rep.losses) == 2 and 3 in rep.frames
    after = system.snapshot().means
    assert after.shape == before.shape and not np.allclose(after, before)


def test_final_optimise_passes_go_over_every_keyframe_when_the_sequence_ends():
    """finish() runs ``final_optimise_passes`` passes over the last frame and every stored keyframe,
    the least recently optimised first, in runs over groups of ``final_optimise_views_per_step``
    frames of ``final_optimise_steps`` steps (whatever the iterations), and reports what they changed."""
    import gs4.slam.optimiser
    from gs4.errors import TrackingError

    system, seq = _system(**{"optimiser.iterations": 2, "final_optimise_passes": 2, "final_optimise_steps": 3,
                             "final_optimise_views_per_step": 2})
    for i in range(16):
        system.step(seq[i])
    keyframes = sorted(system.kept_keyframes)
    assert len(keyframes) >= 4 and 15 not in keyframes
    stale = min(keyframes, key=lambda i: (system._optimised_in_run.get(i, -1), i))
    before = system.snapshot()
    runs = system.optimisation_runs
    configured = system.config.optimiser.views_per_step
    calls = []
    real_optimise = gs4.slam.optimiser.optimise
    gs4.slam.optimiser.optimise = lambda *a, **k: (calls.append(([f.index for f in a[1]], a[3], a[4].views_per_step)), real_optimise(*a, **k))[1]
    try:
        changed = system.finish()
    finally:
        gs4.slam.optimiser.optimise = real_optimise
    after = system.snapshot()
    frames = sorted(set(keyframes) | {15})
    per_pass = -(-len(frames) // 2)
    assert system.optimisation_runs == runs + 2 * per_pass == runs + len(calls)
    assert all(steps == 3 and views == len(group) and len(group) <= 2 for group, steps, views in calls)
    for p in range(2):  # every pass covers each frame once; the last frame and the stalest keyframe come first
        groups = [group for group, _, _ in calls[p * per_pass:(p + 1) * per_pass]]
        assert sorted(i for g in groups for i in g) == frames
        assert set(groups[0]) == {15, stale}
    assert system.config.optimiser.views_per_step == configured  # the final runs' setting does not leak into the others
    assert system.seconds["optimisation"] > 0
    moved = np.any(before.rgb != after.rgb, axis=1) | np.any(before.means != after.means, axis=1)
    assert moved.sum() > 0.5 * len(moved)
    assert set(np.unique(after.frame_id[moved]).tolist()) <= set(changed.tolist())
    # off, nothing changes at the end
    system, seq = _system(**{"optimiser.iterations": 2, "final_optimise_passes": 0})
    for i in range(4):
        system.step(seq[i])
    before = system.snapshot()
    assert len(system.finish()) == 0
    assert np.array_equal(before.rgb, system.snapshot().rgb)
    # a failed final run keeps the map as it was and is noted, not raised
    system._optimise = lambda *a, **k: (_ for _ in ()).throw(TrackingError("optimise: the loss became non-finite"))
    system.config.final_optimise_passes = 2
    assert len(system.finish()) == 0 and np.array_equal(before.rgb, system.snapshot().rgb)
    assert system.failures[-1] == "final optimisation stopped: optimise: the loss became non-finite"
    with pytest.raises(Exception, match="final_optimise_passes"):
        _system(final_optimise_passes=-1)
    with pytest.raises(Exception, match="final_optimise_steps"):
        _system(final_optimise_steps=0)
    with pytest.raises(Exception, match="final_optimise_views_per_step"):
        _system(final_optimise_views_per_step=-1)
    for earlier in ("final_optimise_runs", "final_optimise_length"):  # keys of the earlier scheme are named, not ignored
        with pytest.raises(Exception, match=earlier):
            _system(**{earlier: 4})


def test_keyframes_are_kept_compact_for_the_optimisation():
    """Kept keyframes hold 8-bit colour and no labels (a quarter of a Frame's bytes) and come back as Frames."""
    from gs4.slam.system import KeptFrame

    system, seq = _system(**{"optimiser.iterations": 0})
    for i in range(4):
        system.step(seq[i])
    kept = system.kept_keyframes
    assert kept and set(kept) <= set(system.keyframe_indices)
    for i, k in kept.items():
        assert isinstance(k, KeptFrame) and k.rgb.dtype == np.uint8
        f = k.frame()
        assert f.index == i and f.labels is None and f.rgb.dtype == np.float32
        np.testing.assert_allclose(f.rgb, seq[i].rgb, atol=0.5 / 255 + 1e-6)
        np.testing.assert_array_equal(f.depth, seq[i].depth)
    full = seq[0]
    assert k.rgb.nbytes + k.depth.nbytes < 0.4 * (full.rgb.nbytes + full.depth.nbytes + full.rgb[..., 0].astype(np.int64).nbytes)


def test_finish_moves_gaussians_with_the_last_keyframes_loop_closure():
    """A run that ends on a keyframe whose loop-closure search still runs in the background:
    finish() adds the loop closure, and the Gaussians of the corrected frames follow their
    frames' poses while the others stay put."""
    import dataclasses

    from gs4.slam.tracking import TrackerConfig, make_tracker

    w, h = 160, 120
    seq = open_sequence(shared_data_dir() / "icl_livingroom1_micro", width=w, height=h)
    out = [seq[i] for i in range(30)]
    walk = out + [dataclasses.replace(f, index=30 + k) for k, f in enumerate(reversed(out))]
    inline = make_tracker(TrackerConfig(edge_search="inline"))
    last_loop = max(new for f in walk for new, _ in inline.track(f).loop_closures)
    cfg = load_system_config(None, {
        "predictor.kind": "backprojection", "tracker.edge_search": "background", "optimiser.iterations": 0,
        "eval.live": False, "data.width": w, "data.height": h,
    })
    system = SLAMSystem(cfg, K=seq.K, width=w, height=h, class_names=seq.class_names)
    for f in walk[: last_loop + 1]:
        assert system.step(f).tracking_ok
    assert all(new != last_loop for new, _ in system.tracker.graph.loop_closures)
    g = system.map.view()
    means, ids = g.means.clone(), g.frame_id.clone()
    before = system.trajectory()
    moved = system.finish()
    assert any(new == last_loop for new, _ in system.tracker.graph.loop_closures)
    assert len(moved) > 0
    after = system.trajectory()
    for i in moved.tolist():
        assert not np.allclose(after[i], before[i])
    hit = np.isin(ids.numpy(), moved)
    delta = (system.map.view().means - means).norm(dim=1).numpy()
    assert hit.any() and (delta[hit] > 0).all() and (delta[~hit] == 0).all()
    assert len(system.finish()) == 0


def test_tracking_failure_keeps_last_good_map():
    from dataclasses import replace

    system, seq = _system()
    system.step(seq[0])
    n = system.num_gaussians
    bad = replace(seq[1], depth=np.zeros((H, W), np.float32))
    r = system.step(bad)
    assert not r.tracking_ok and "frame 1" in " ".join(system.failures)
    assert system.num_gaussians == n


def test_save_and_export(tmp_path):
    system, seq = _system()
    for i in range(2):
        system.step(seq[i])
    system.save(tmp_path / "map.pt")
    rgb, sem = system.export_ply(tmp_path)
    ply = PlyData.read(str(rgb))
    names = [p.name for p in ply["vertex"].properties]
    assert names[:3] == ["x", "y", "z"] and "label" in names and len(ply["vertex"]) == system.num_gaussians
    from gs4.io import decode_trajectory, load_map

    g, meta = load_map(tmp_path / "map.pt")
    assert len(g) == system.num_gaussians
    traj = decode_trajectory(meta["trajectory"])
    assert sorted(traj) == [0, 1]
    np.testing.assert_allclose(traj[1], system.trajectory()[1])


def _cli(args, **kw):
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    return subprocess.run([sys.executable, "-m", "gs4.cli", *args], capture_output=True, text=True, env=env, **kw)


def test_gs4_run_writes_every_output(shared_data, tmp_path):
    out = tmp_path / "run"
    r = _cli(["run", "--data", str(shared_data / "icl_livingroom1_micro"), "--frames", "6", "--width", str(W), "--height", str(H),
              "--tracker", "gt", "--predictor", "backprojection", "--opt-iters", "1", "--out", str(out), "--quiet"])
    assert r.returncode == 0, r.stderr
    for name in ("metrics.json", "map.ply", "map_semantic.ply", "map.pt", "trajectory.txt", "config.yaml", "psnr.png", "gaussians.png", "trajectory.png"):
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    for key in ("frames", "psnr", "ssim", "lpips", "depth_l1_cm", "miou_2d", "miou_3d", "ate_rmse_cm", "num_gaussians", "fps", "seconds_per_stage"):
        assert key in m, key
    assert m["frames"] == 6 and m["evaluated_frames"] == [0, 5] and m["psnr"] > 12
    # no pose corrections with ground-truth poses: the optimisation ran exactly on the keyframes
    assert m["keyframes"][0] == 0 and m["optimised_at"] == m["keyframes"]
    assert m["lpips"] is None and m["lpips_note"]
    assert len((out / "trajectory.txt").read_text().strip().splitlines()) == 7


def test_gs4_run_3d_metrics_against_the_observed_surface(tmp_path):
    """A synthetic scene knows its mesh: metrics.json has the 3D figures against what the
    evaluated frames observed and against the whole mesh, which a 6-frame walk sees a small part of."""
    out = tmp_path / "run"
    r = _cli(["run", "--data", "synthetic:seed=3,frames=6", "--width", str(W), "--height", str(H), "--tracker", "gt",
              "--predictor", "backprojection", "--opt-iters", "0", "--out", str(out), "--quiet"])
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    seen, full = m["reconstruction"], m["reconstruction_full_mesh"]
    assert 0.02 < seen["observed_fraction"] < 0.8 and "observed_fraction" not in full
    assert seen["completion_ratio"] > full["completion_ratio"] + 0.1 and seen["accuracy"] == full["accuracy"]
    assert m["miou_3d"] is not None and m["miou_3d_full_mesh"] is not None and m["reconstruction_note"]


def test_gs4_run_bad_inputs_are_one_line_errors(shared_data, tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("base: base.yaml\nmapping:\n  silhouete_threshold: 0.3\n")
    r = _cli(["run", "--data", str(shared_data / "icl_livingroom1_noisy5"), "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and "unknown key 'mapping.silhouete_threshold'" in r.stderr and "bad.yaml" in r.stderr
    assert "Traceback" not in r.stderr
    r = _cli(["run", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and "no such folder" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = _cli(["run", "--data", str(shared_data / "icl_livingroom1_noisy5"), "--out", str(blocker / "sub")])
    assert r.returncode == 2 and "cannot be written" in r.stderr


def test_gs4_run_stops_at_unreadable_frame_and_keeps_results(tmp_path):
    from tests.data.test_readers import make_icl

    root = make_icl(tmp_path / "seq", n=6)
    victim = root / "image" / "00004.jpg"
    victim.write_bytes(victim.read_bytes()[:30])
    out = tmp_path / "run"
    r = _cli(["run", "--data", str(root), "--tracker", "gt", "--predictor", "backprojection", "--opt-iters", "0", "--out", str(out), "--quiet"])
    assert r.returncode == 2 and "frame 4" in r.stderr and "00004.jpg" in r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 4 and m["stopped"]
    assert (out / "map.ply").is_file()


def test_semantic_confusion_counts_uncovered_pixels_as_misses():
    from gs4.metrics import miou
    from gs4.slam.evaluation import semantic_confusion

    gt = np.array([[0, 0, 1, 1], [0, 0, 1, 255]], dtype=np.int64)
    pred = np.array([[0, 255, 1, 0], [0, 0, 255, 1]], dtype=np.int64)
    conf = semantic_confusion(pred, gt, 3)
    assert conf.shape == (3, 4)
    assert conf[0, 0] == 3 and conf[0, 3] == 1  # one class-0 pixel not covered
    assert conf[1, 1] == 1 and conf[1, 0] == 1 and conf[1, 3] == 1
    # class 0: tp 3, fn 1 (missed), fp 1 -> 3/5; class 1: tp 1, fn 2, fp 0 -> 1/3
    assert abs(miou(conf[:, :-1], conf[:, -1]) - (3 / 5 + 1 / 3) / 2) < 1e-9


def test_gs4_run_resume_continues_a_saved_run(shared_data, tmp_path):
    common = ["--data", str(shared_data / "icl_livingroom1_micro"), "--width", str(W), "--height", str(H), "--tracker", "open3d",
              "--predictor", "backprojection", "--opt-iters", "0", "--quiet"]
    first = tmp_path / "first"
    r = _cli(["run", *common, "--frames", "4", "--out", str(first)])
    assert r.returncode == 0, r.stderr
    n_first = json.loads((first / "metrics.json").read_text())["num_gaussians"]
    second = tmp_path / "second"
    r = _cli(["run", *common, "--frames", "8", "--resume", str(first / "map.pt"), "--out", str(second)])
    assert r.returncode == 0, r.stderr
    m = json.loads((second / "metrics.json").read_text())
    assert m["frames"] == 8 and m["evaluated_frames"] == [0, 5]
    assert m["num_gaussians"] >= n_first and m["ate_rmse_cm"] is not None and m["ate_rmse_cm"] < 5.0
    traj_lines = (second / "trajectory.txt").read_text().strip().splitlines()[1:]
    assert len(traj_lines) == 8
    # the first run's poses are kept as they were
    first_lines = (first / "trajectory.txt").read_text().strip().splitlines()[1:]
    assert traj_lines[:3] == first_lines[:3]


def test_rows_of_frames_sorted_and_unsorted():
    import torch

    fid = torch.tensor([0, 0, 1, 3, 3, 3, 7])
    rows = rows_of_frames(fid, np.array([3, 0, 5]))
    assert sorted(rows.tolist()) == [0, 1, 3, 4, 5]
    shuffled = torch.tensor([3, 0, 7, 0, 3])
    assert sorted(rows_of_frames(shuffled, np.array([0, 7])).tolist()) == [1, 2, 3]


def test_baseline_mapper_densifies_and_optimises():
    system, seq = _system(mapper="baseline", **{"baseline.iterations": 2, "baseline.pixel_stride": 2})
    r0 = system.step(seq[0])
    assert r0.added > 0.5 * (W // 2) * (H // 2)  # about one Gaussian per (strided) pixel with depth
    before = system.snapshot().means.copy()
    r1 = system.step(seq[1])
    assert r1.tracking_ok and r1.num_gaussians >= r0.num_gaussians
    assert not np.allclose(system.snapshot().means[: len(before)], before)  # mapping iterations moved them
    assert np.isfinite(system.render_view(seq[1].T_world_camera).rgb).all()


@pytest.mark.parametrize("kind", ["learned", "backprojection"])
def test_prediction_in_the_camera_frame_moved_to_the_world_is_the_prediction_at_the_pose(kind):
    """The system predicts at the identity pose while the tracker works and moves the result:
    that must be what the predictor gives at the pose itself (the pose only places the Gaussians)."""
    from gs4.camera import quat_to_rotmat
    from gs4.slam.system import camera_to_world

    system, seq = _system(**{"predictor.kind": kind, "predictor.missing_depth": "far"})
    frame = seq[7]
    frame.depth[:10, :10] = 0.0  # cells without depth become far stand-ins, placed by the pose too
    T = frame.T_world_camera
    assert not np.allclose(T, np.eye(4), atol=0.05)
    direct = system.predictor.predict(frame, stage=2, T_world_camera=T)
    moved = camera_to_world(system.predictor.predict(frame, stage=2, T_world_camera=np.eye(4)), T)
    for name in ("means", "log_scales", "opacity_logits", "colors", "sem_logits", "features", "frame_id", "measured"):
        torch.testing.assert_close(getattr(moved, name), getattr(direct, name), atol=2e-5, rtol=1e-5, msg=name)
    # the same shapes in the world (the far stand-ins are isotropic: any rotation is theirs)
    def covariances(g):
        R = quat_to_rotmat(g.quats)
        return R @ torch.diag_embed(g.scales ** 2) @ R.transpose(-1, -2)

    scale = covariances(direct).abs().amax()
    torch.testing.assert_close(covariances(moved), covariances(direct), atol=1e-5 * float(scale), rtol=1e-4)
    # and a step maps the same Gaussians as predicting at the tracked pose did
    result = system.step(frame)
    assert result.tracking_ok and result.added > 0
    assert result.timings["prediction"] >= 0 and result.timings["tracking"] > 0


@pytest.mark.parametrize("predict_on", ["every_frame", "keyframes"])
def test_the_predictor_runs_on_the_frames_predict_on_names(predict_on):
    system, seq = _system(predict_on=predict_on)
    calls = []
    predict = system.predictor.predict

    def counting(frame, *args, **kwargs):
        calls.append(frame.index)
        return predict(frame, *args, **kwargs)

    system.predictor.predict = counting
    results = [system.step(seq[i]) for i in range(12)]
    keyframes = [r.frame_index for r in results if r.is_keyframe]
    assert 1 < len(keyframes) < 12
    predicted = list(range(12)) if predict_on == "every_frame" else keyframes
    assert calls == predicted
    # Only the frames predicted on bring Gaussians, every frame is tracked and evaluated.
    assert {r.frame_index for r in results if r.added > 0} <= set(predicted)
    assert set(system.map.view().frame_id.tolist()) <= set(predicted)
    assert all(r.tracking_ok for r in results) and [r.eval["frame"] for r in results if r.eval] == list(range(0, 12, 2))


def test_a_recording_that_brightens_gets_exposures_that_the_evaluation_and_a_resume_use(tmp_path):
    """Frames recorded ever brighter (auto-exposure): each keyframe's fitted exposure follows,
    the map keeps the first frame's colours, the evaluation renders through the exposures
    (and is closer to the frames than without), and a saved map brings them back."""
    import dataclasses

    from gs4.errors import CheckpointError
    from gs4.io import load_map, save_map

    def brighter(f, k):  # 4 % brighter per frame, from a dimmer start that does not saturate
        return dataclasses.replace(f, rgb=np.clip(0.7 * (1.0 + 0.04 * k) * f.rgb, 0, 1).astype(np.float32))

    runs = {}
    for on in (True, False):
        system, seq = _system(**{"exposure": on, "predict_on": "every_frame"})
        frames = [brighter(seq[i], i) for i in range(7)]
        results = [system.step(f) for f in frames]
        runs[on] = (system, frames, results)
    system, frames, results = runs[True]
    mapped = sorted(system._exposures)
    assert mapped[0] == 0 and len(mapped) >= 3
    np.testing.assert_allclose(system.exposure_of(0), [1, 1, 1, 0, 0, 0], atol=1e-6)
    gains = [system.exposure_of(i)[:3].mean() for i in mapped]
    assert all(b > a for a, b in zip(gains, gains[1:])) and gains[-1] > 1.1, gains
    assert system.exposure_of(3)[:3].mean() > 1.05  # between mapped frames: interpolated
    assert not runs[False][0]._exposures
    psnr_on = np.mean([r.eval["psnr"] for r in results if r.eval is not None])
    psnr_off = np.mean([r.eval["psnr"] for r in runs[False][2] if r.eval is not None])
    assert psnr_on > psnr_off + 0.3, (psnr_on, psnr_off)
    view = system.render_view(frames[6].T_world_camera, exposure=system.exposure_of(6))
    plain = system.render_view(frames[6].T_world_camera)
    assert view.rgb.mean() > plain.rgb.mean() * 1.1

    system.save(tmp_path / "map.pt")
    again, seq = _system(**{"tracker.kind": "gt"})
    last = frames[system.last_frame_index]
    again.resume(tmp_path / "map.pt", last)
    for i in mapped:
        np.testing.assert_allclose(again.exposure_of(i), system.exposure_of(i))
    assert again._exposure_steps == system._exposure_steps
    g, meta = load_map(tmp_path / "map.pt")
    meta["exposures"] = {"2": [1.0, 0.0, 1.0, 0.0, 0.0, 0.0]}
    save_map(tmp_path / "bad.pt", g, meta)
    with pytest.raises(CheckpointError, match="exposures"):
        _system()[0].resume(tmp_path / "bad.pt", last)


def test_a_camera_back_at_the_start_measures_its_exposure_against_the_first_keyframes_too():
    """The exposure of a frame is measured against the latest keyframe and the nearest older
    ones, weighted by how many measurements each one's own exposure rests on: a frame back
    at the first keyframe's view comes out near the first keyframe's exposure even when the
    chain of measurements that led there drifted."""
    system, seq = _system()
    for i in range(0, 60, 10):  # far enough apart that each frame is a keyframe
        system.step(seq[i])
    latest = max(system._exposures)
    assert system._exposure_steps[0] == 0 and system._exposure_steps[latest] > 0
    drifted = system._exposures[latest].copy()
    drifted[:3] *= 1.3  # as if the chain had drifted by 30 %
    system._exposures[latest] = drifted
    back = system._measure_exposure(seq[0], seq[0].T_world_camera)
    only_latest = drifted[:3].mean()
    assert abs(back[:3].mean() - 1.0) < 0.5 * abs(only_latest - 1.0), (back, drifted)
