"""Predictor training: loss helpers against naive references, the scene cache, the loop with resume, torchrun with two processes, the shipped configs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from gs4.config import load_config, to_dict
from gs4.errors import ConfigError
from gs4.models import load_predictor
from gs4.train.losses import class_balance_weights, covisibility_mask, token_label_distribution, token_seg_loss
from gs4.train.predictor import train
from gs4.train.predictor_config import TrainPredictorConfig, load_train_config
from gs4.train.refiner import RefinerTrainConfig
from gs4.train.samples import scene_class_counts
from gs4.train.scenes import Scene

REPO = Path(__file__).resolve().parents[2]


def test_token_label_distribution_matches_counting():
    rng = np.random.default_rng(0)
    lab = rng.integers(0, 5, (2, 16, 24))
    lab[0, :8, :8] = 255
    got = token_label_distribution(torch.from_numpy(lab), 8, 5).numpy()
    for b in range(2):
        for i in range(2):
            for j in range(3):
                patch = lab[b, i * 8 : i * 8 + 8, j * 8 : j * 8 + 8].reshape(-1)
                patch = patch[patch != 255]
                want = np.bincount(patch, minlength=5) / max(1, patch.size) if patch.size else np.zeros(5)
                np.testing.assert_allclose(got[b, i, j], want, atol=1e-6)


def test_class_balanced_segmentation_ce_against_a_loop():
    """class_balance_weights: freq ** -power, clipped about the median, mean 1 over the pixels;
    token_seg_loss with them is the per-cell sum of w_c t_c (-log p_c), averaged over kept cells."""
    counts = torch.tensor([1000, 100, 10, 0, 1])
    w = class_balance_weights(counts, 0.5, max_ratio=4.0)
    freq = counts.double() / counts.sum()
    raw = np.array([f ** -0.5 if c > 0 else np.nan for c, f in zip(counts.tolist(), freq.tolist())])
    med = np.median(raw[counts.numpy() > 0])  # 4 seen classes: mean of the middle two
    want = np.clip(raw, med / 4, med * 4)
    want[3] = np.nanmax(want)
    want = want / np.nansum(np.where(counts.numpy() > 0, want * freq.numpy(), 0.0))
    np.testing.assert_allclose(w.numpy(), want, rtol=1e-5)
    assert float((w.double() * freq).sum()) == pytest.approx(1.0) and w[0] < w[1] < w[2]
    assert torch.equal(class_balance_weights(counts, 0.0), torch.ones(5))
    rng = np.random.default_rng(1)
    logits = torch.from_numpy(rng.normal(size=(2, 6, 5))).float()
    target = torch.from_numpy(rng.dirichlet(np.ones(5), (2, 6))).float()
    target[0, 1] = 0.0  # unlabelled cell
    valid = torch.ones(2, 6, dtype=torch.bool)
    valid[1, 4] = False
    ref, n = 0.0, 0
    for b in range(2):
        for t in range(6):
            if valid[b, t] and float(target[b, t].sum()) > 0.5:
                logp = torch.log_softmax(logits[b, t].double(), -1)
                ref += float(-(w.double() * target[b, t].double() * logp).sum())
                n += 1
    assert float(token_seg_loss(logits, target, valid, w)) == pytest.approx(ref / n, rel=1e-5)
    assert float(token_seg_loss(logits, target, valid, torch.ones(5))) == pytest.approx(float(token_seg_loss(logits, target, valid)))
    # the counts: labelled pixels with depth, per class
    lab = np.array([[[0, 1, 1, 255], [2, 2, 2, 7]]], np.uint8)
    dep = np.array([[[1, 1, 0, 1], [1, 1, 1, 1]]], np.uint16)
    sc = Scene("fake", np.zeros((1, 2, 4, 3), np.uint8), dep, lab, np.eye(3), np.eye(4)[None])
    assert scene_class_counts([sc, sc], 3).tolist() == [2, 2, 6]


def test_covisibility_mask_wall_and_shift():
    H, W = 24, 32
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    depth = torch.full((H, W), 2.0)
    T0 = torch.eye(4)
    assert covisibility_mask(depth, K, T0, depth, K, T0).all()
    # Target camera 0.5 m to the right looking at the same wall: its right part is unseen by the source.
    T1 = torch.eye(4)
    T1[0, 3] = 0.5
    m = covisibility_mask(depth, K, T1, depth, K, T0)
    u_src = torch.arange(W) + 0.5 * 30.0 / 2.0  # target pixel u lands at u + fx * 0.5 / z in the source
    np.testing.assert_array_equal(m[0].numpy(), (torch.round(u_src) < W).numpy())
    # Something in front of the wall in the source view occludes the target's view of the wall.
    occluded = depth.clone()
    occluded[:, :8] = 1.0
    m2 = covisibility_mask(depth, K, T0, occluded, K, T0)
    assert not m2[:, :8].any() and m2[:, 8:].all()


def _write_fake_scene(cfg, seed: int, frames: int = 16) -> None:
    """A textured box room seen by a camera moving sideways, cached as the synthetic scene of ``seed``."""
    rng = np.random.default_rng(seed)
    W, H = cfg.data.width, cfg.data.height
    K = np.array([[0.8 * W, 0, (W - 1) / 2], [0, 0.8 * W, (H - 1) / 2], [0, 0, 1]])
    tex = rng.random((H, W + 4 * frames, 3))
    rgb, depth, labels, T = [], [], [], []
    for f in range(frames):
        rgb.append((tex[:, 2 * f : 2 * f + W] * 255).astype(np.uint8))
        d = np.full((H, W), 2.0)
        d[H // 2 :] = 1.5
        depth.append((d * 1000).astype(np.uint16))
        lab = np.zeros((H, W), np.uint8)
        lab[H // 2 :] = 1
        labels.append(lab)
        t = np.eye(4)
        t[0, 3] = 0.02 * f
        T.append(t)
    cfg.data.cache().write(Scene(cfg.data.spec(seed), np.stack(rgb), np.stack(depth), np.stack(labels), K, np.stack(T)))


def _tiny_config(tmp_path: Path, steps: int) -> TrainPredictorConfig:
    cfg = load_train_config(REPO / "static_configs" / "train_predictor.yaml")
    d = to_dict(cfg)
    d["data"].update(cache_dir=str(tmp_path / "cache"), first_seed=1, num_scenes=2, val_first_seed=900000, val_scenes=1,
                     frames_per_scene=16, width=64, height=48, views=2, min_offset=2, max_offset=4)
    d.update(curriculum=[{"steps": steps, "width": 64, "height": 48}], batch_size=2, out_dir=str(tmp_path / "run"),
             log_every=1, val_every=2, warmup_steps=1, ckpt_every_s=0.0, threads=1)
    d["model"]["backbone"].update(pretrained="none", freeze_stem=False)
    from gs4.config import from_dict

    cfg = from_dict(TrainPredictorConfig, d)
    for s in [1, 2, 900000]:
        _write_fake_scene(cfg, s)
    return cfg


def test_train_resume_and_export(tmp_path):
    cfg = _tiny_config(tmp_path, steps=4)
    # First run stops after 2 steps (a shortened curriculum), the second resumes to 4.
    from dataclasses import replace

    short = replace(cfg, curriculum=[replace(cfg.curriculum[0], steps=2)])
    out = train(short)
    assert torch.load(out / "last.pt", weights_only=False)["step"] == 2
    out = train(cfg)
    ck = torch.load(out / "last.pt", weights_only=False)
    assert ck["step"] == 4
    steps = [r["step"] for r in map(json.loads, (out / "log.jsonl").read_text().splitlines()) if r["split"] == "train"]
    assert steps == [1, 2, 3, 4]
    val = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines() if '"val"' in line]
    assert val and all(np.isfinite(v["psnr_in_s2"]) for v in val)
    model = load_predictor(out / "predictor.pt")
    assert model.config.stages == [2, 3, 4]
    assert (out / "curve.png").stat().st_size > 1000 and (out / "config.yaml").is_file()


def test_held_out_seeds_are_refused(tmp_path):
    cfg = _tiny_config(tmp_path, steps=1)
    from dataclasses import replace

    with pytest.raises(ConfigError, match="held-out"):
        replace(cfg.data, first_seed=999_999, num_scenes=2).train_seeds()


def test_torchrun_two_cpu_processes(tmp_path):
    cfg = _tiny_config(tmp_path, steps=2)
    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(yaml.safe_dump(to_dict(cfg)))
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "gs4.train.predictor",
           "--config", str(cfg_path)]
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert ck["step"] == 2 and len(ck["rng"]) == 2
    # Each process drew its own samples (its own data stream).
    assert ck["rng"][0]["numpy_gen"] != ck["rng"][1]["numpy_gen"]


def test_mirror_augmentation_keeps_multiview_geometry():
    """A point seen in two views projects to mirrored pixels after the augmentation."""
    from gs4.train.samples import augment_views

    H, W = 12, 16
    K = np.array([[20.0, 0, 7.3], [0, 20.0, 5.5], [0, 0, 1]])
    T = np.stack([np.eye(4), np.eye(4)])
    T[1, :3, 3] = [0.2, 0.1, 0.0]
    c, s = np.cos(0.3), np.sin(0.3)
    T[1, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    X = np.array([0.3, -0.1, 2.0, 1.0])

    def project(K, T_wc, X):
        p = np.linalg.inv(T_wc) @ X
        return K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]

    rgb = np.random.default_rng(0).random((2, H, W, 3)).astype(np.float32)
    for seed in range(10):
        rng = np.random.default_rng(seed)
        flip = rng.random() < 0.5
        rng = np.random.default_rng(seed)
        _, _, _, K2, T2 = augment_views(rgb, np.ones((2, H, W), np.float32), np.zeros((2, H, W), np.int64), K, T, rng)
        for v in range(2):
            u, vv = project(K, T[v], X)
            X2 = np.diag([-1.0, 1, 1, 1]) @ X if flip else X
            u2, vv2 = project(K2, T2[v], X2)
            np.testing.assert_allclose([u2, vv2], [W - 1 - u if flip else u, vv], atol=1e-9)
            assert np.allclose(T2[v, :3, :3] @ T2[v, :3, :3].T, np.eye(3)) and np.linalg.det(T2[v, :3, :3]) > 0


def test_roll_and_zoom_augmentation_move_pixels_with_the_camera():
    """A rolled / zoomed view shows each point where the rolled camera of scaled focal length
    projects it, at the point's own depth and label; what it did not see is missing; the pose
    stays rigid with the same centre."""
    from gs4.train.samples import augment_views, turn_views

    H, W = 60, 80
    K = np.array([[50.0, 0, 38.3], [0, 50.0, 30.5], [0, 0, 1]])
    T = np.eye(4)[None].copy()
    T[0, :3, 3] = [0.5, -0.2, 1.0]
    c, s = np.cos(0.4), np.sin(0.4)
    T[0, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    u, v = 55, 22  # a marked pixel, 16.7 px right of and 8.5 px above the principal point
    rgb = np.zeros((1, H, W, 3), np.float32)
    rgb[0, v, u] = 1.0
    depth = np.full((1, H, W), 2.0, np.float32)
    depth[0, v, u] = 3.0
    labels = np.zeros((1, H, W), np.int64)
    labels[0, v, u] = 7
    X = T[0] @ np.array([(u - K[0, 2]) / K[0, 0] * 3.0, (v - K[1, 2]) / K[1, 1] * 3.0, 3.0, 1.0])  # the marked point
    for angle, zoom in ((30.0, 1.0), (-20.0, 1.0), (0.0, 1.4), (25.0, 1.3), (0.0, 0.8)):
        rgb2, depth2, lab2, K2, T2 = turn_views(rgb, depth, labels, K, T, angle, zoom)
        np.testing.assert_allclose(K2, [[50.0 * zoom, 0, 38.3], [0, 50.0 * zoom, 30.5], [0, 0, 1]])
        p = np.linalg.inv(T2[0]) @ X
        u2, v2 = K2[0, 0] * p[0] / p[2] + K2[0, 2], K2[1, 1] * p[1] / p[2] + K2[1, 2]
        a = np.deg2rad(angle)  # counter-clockwise on screen (y down) for a positive angle
        du, dv = u - K[0, 2], v - K[1, 2]
        expected = [K[0, 2] + zoom * (du * np.cos(a) + dv * np.sin(a)), K[1, 2] + zoom * (-du * np.sin(a) + dv * np.cos(a))]
        np.testing.assert_allclose([u2, v2], expected, atol=1e-9)
        np.testing.assert_allclose(p[2], 3.0, atol=1e-9)
        iu, iv = round(u2), round(v2)
        assert rgb2[0, iv, iu].max() > 0.1 and depth2[0, iv, iu] == 3.0 and lab2[0, iv, iu] == 7
        if zoom <= 1.0:  # a corner nothing saw
            assert depth2[0, 0, 0] == 0.0 and lab2[0, 0, 0] == 255 and rgb2[0, 0, 0].max() == 0.0
        elif angle == 0.0:  # a zoom in alone sees only what the original saw
            assert (depth2 > 0).all() and (lab2 != 255).all()
        assert lab2.dtype == labels.dtype and set(np.unique(lab2)) <= {0, 7, 255}
        assert np.allclose(T2[0, :3, :3] @ T2[0, :3, :3].T, np.eye(3)) and np.allclose(T2[0, :3, 3], T[0, :3, 3])
    # through augment_views: a drawn angle and factor, and none by default (the random stream unchanged)
    _, d_roll, _, _, _ = augment_views(rgb, depth, labels, K, T, np.random.default_rng(1), roll_deg=45.0)
    _, _, _, K_zoom, _ = augment_views(rgb, depth, labels, K, T, np.random.default_rng(1), zoom_max=1.5)
    _, d_none, _, K_none, _ = augment_views(rgb, depth, labels, K, T, np.random.default_rng(1))
    assert (d_roll == 0).any() and not (d_none == 0).any()
    assert 50.0 < K_zoom[0, 0] <= 75.0 and K_none[0, 0] == 50.0


def test_evaluate_frames_semantic_scores():
    """Pooled rendered-semantics scores: a predictor that says "wall" everywhere on a half wall, half floor frame."""
    from gs4.data.frame import Frame
    from gs4.models import BackprojectionPredictor
    from gs4.train.evaluation import evaluate_frames

    H, W = 48, 64
    labels = np.zeros((H, W), np.int64)
    labels[:, W // 2:] = 1  # floor
    labels[:4] = 255  # unlabelled rows are ignored
    K = np.array([[60.0, 0, (W - 1) / 2], [0, 60.0, (H - 1) / 2], [0, 0, 1]])
    f = Frame(np.full((H, W, 3), 0.5, np.float32), np.full((H, W), 2.0, np.float32), K, np.eye(4), labels, index=0)
    conf: list = []
    ev = evaluate_frames(BackprojectionPredictor(20, 0), [(f, None)], 2, 0, confusion_out=conf)  # zero class logits: argmax is class 0
    assert ev["pixel_acc_in"] == pytest.approx(50.0)
    assert ev["miou_gt_in"] == pytest.approx(25.0)  # wall IoU 0.5, floor 0
    assert ev["miou_in"] == pytest.approx(25.0)
    # the pooled confusion matrix: all labelled pixels predicted wall, half of them floor in the ground truth
    n = (H - 4) * W // 2
    assert len(conf) == 1 and conf[0].shape == (20, 20)
    assert int(conf[0][0, 0]) == n and int(conf[0][1, 0]) == n and int(conf[0].sum()) == 2 * n


def test_semantic_branch_training_moves_only_the_branch(tmp_path):
    """train_part semantic_branch: from a checkpoint, only the branch's weights change; the
    phases' semantic_scale reaches the loss; bad settings are named."""
    from dataclasses import replace

    from gs4.config import from_dict
    from gs4.models.predictor import Predictor
    from gs4.models.predictor_checkpoint import predictor_state
    from gs4.train.common import save_checkpoint

    cfg = _tiny_config(tmp_path, steps=2)
    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    save_checkpoint(start, predictor_state(Predictor(cfg.model), half=True))
    d = to_dict(cfg)
    d["model"]["semantic_branch"] = True
    d["data"]["views"] = 1
    d["loss"]["class_balance"] = 0.5
    d.update(train_part="semantic_branch", init_checkpoint=str(start), lr=0.01, val_every=100,
             curriculum=[{"steps": 2, "width": 64, "height": 48}, {"steps": 1, "width": 64, "height": 48, "semantic_scale": 1.0}])
    out = train(from_dict(TrainPredictorConfig, d))
    before = torch.load(start, weights_only=False)["model"]
    after = torch.load(out / "predictor.pt", weights_only=False)["model"]
    assert set(after) == set(before) | {f"sem_branch.{k}" for k in before if k.split(".")[0] in ("backbone", "token_proj", "attention", "sem_head")}
    for k, v in before.items():
        torch.testing.assert_close(after[k], v, rtol=0, atol=0)  # the main model is the checkpoint's
    moved = [k for k in after if k.startswith("sem_branch.") and not torch.equal(after[k], before[k[len("sem_branch."):]])]
    assert any(k.startswith("sem_branch.sem_head.") for k in moved) and any(k.startswith("sem_branch.backbone.") for k in moved)
    recs = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines() if '"train"' in line]
    assert [r["semantic_scale"] for r in recs] == [0.5, 0.5, 1.0] and all(np.isfinite(r["token_seg"]) for r in recs)
    # class balance: the weights come from the training scenes, are logged and kept for a resume
    cw = torch.load(out / "last.pt", weights_only=False)["class_weights"]
    scenes = [cfg.data.cache().load(cfg.data.spec(s)) for s in (1, 2)]
    torch.testing.assert_close(cw, class_balance_weights(scene_class_counts(scenes, cfg.model.num_classes), 0.5))
    logged = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines() if '"class_weights"' in line]
    assert len(logged) == 1 and logged[0]["weights"] == pytest.approx(cw.tolist(), abs=1e-4)
    with pytest.raises(ConfigError, match="loss.class_balance"):
        replace(cfg, loss=replace(cfg.loss, class_balance=1.5))
    exported = load_predictor(out / "predictor.pt")
    assert exported.config.semantic_branch
    # logit adjustment: the exported model adds -log(w_c) to its class logits at inference
    assert exported.inference.class_logit_bias == pytest.approx((-torch.log(cw)).tolist(), abs=1e-5)
    with pytest.raises(ConfigError, match="train_part"):
        replace(cfg, train_part="heads")
    with pytest.raises(ConfigError, match="no branch"):
        replace(cfg, train_part="semantic_branch", init_checkpoint=str(start))
    with pytest.raises(ConfigError, match=r"curriculum\[0\].semantic_scale"):
        replace(cfg, curriculum=[replace(cfg.curriculum[0], semantic_scale=0.5)])


def test_backbone_lr_scale_groups_or_freezes_the_pretrained_blocks():
    """The pretrained stem and MBConv blocks go into a group at backbone_lr_scale; at 0 they are
    frozen (no gradient, in no group) while the depth stem, the fresh stride-32 block and the
    heads still train; a negative factor is named."""
    from dataclasses import replace

    from gs4.models.predictor import Predictor
    from gs4.train.schedule import param_groups

    cfg = load_train_config(REPO / "static_configs" / "train_predictor.yaml")
    model = Predictor(cfg.model)
    names = {id(p): n for n, p in model.named_parameters()}
    pre_names = {n for n, p in model.named_parameters() if p.requires_grad and (n.startswith("backbone.stages.1.") or n.startswith("backbone.stages.2."))}
    assert pre_names and all(n.startswith("backbone.stem.") or n.startswith("backbone.stages.0.") for n, p in model.named_parameters() if not p.requires_grad)
    groups = param_groups(model, cfg)
    assert [g["lr_scale"] for g in groups] == [1.0, 0.3]
    assert {names[id(p)] for p in groups[1]["params"]} == pre_names
    frozen = param_groups(model, replace(cfg, backbone_lr_scale=0.0))
    assert [g["lr_scale"] for g in frozen] == [1.0]
    assert {names[id(p)] for p in frozen[0]["params"]} == {names[id(p)] for p in groups[0]["params"]}
    assert not any(p.requires_grad for n, p in model.named_parameters() if n in pre_names)
    trained = {names[id(p)] for p in frozen[0]["params"]}
    assert any(n.startswith("backbone.depth_stem.") for n in trained) and any(n.startswith("backbone.stages.3.") for n in trained)
    with pytest.raises(ConfigError, match="backbone_lr_scale"):
        replace(cfg, backbone_lr_scale=-0.1)


def test_cli_set_is_repeatable():
    """``--set`` takes several overrides and may be given more than once; none is dropped."""
    import argparse

    from gs4.train.predictor import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--set", "lr=0.1", "seed=3", "--set", "batch_size=2"])
    assert args.set == ["lr=0.1", "seed=3", "batch_size=2"]
    cfg = load_train_config(REPO / "static_configs" / "train_predictor.yaml", args.set)
    assert (cfg.lr, cfg.seed, cfg.batch_size) == (0.1, 3, 2)
    assert parser.parse_args([]).set == []


def test_every_shipped_training_config_parses():
    """static_configs/train_*.yaml (through their base: chains) and the resolved configs of the
    shipped runs in docs/training/ load; a config whose start is another run's output names the
    missing input when the run starts, before it writes anything."""
    names = sorted((REPO / "static_configs").glob("train_*.yaml")) + sorted((REPO / "docs" / "training").glob("*_config.yaml"))
    assert len(names) >= 9
    for path in names:
        cfg = load_config(path, RefinerTrainConfig) if "refiner" in path.name else load_train_config(path)
        assert cfg.out_dir, path
    balanced = load_train_config(REPO / "static_configs" / "train_semantic_balanced.yaml", ["out_dir=/nonexistent/run"])
    with pytest.raises(ConfigError, match="init_checkpoint.*runs/train_semantic/predictor.pt"):
        train(balanced)
    assert not Path("/nonexistent/run").exists()


def test_scene_cache_keeps_what_it_renders(tmp_path):
    """A synthetic scene rendered into the cache reads back as the sequence's frames (colour
    8-bit, depth to the millimetre), from its file alone; a damaged file is a DataError naming it."""
    from gs4.data import open_sequence
    from gs4.errors import DataError
    from gs4.train.scenes import SceneCache

    spec = "synthetic:seed=5,frames=3,noise=1"
    cache = SceneCache(str(tmp_path), 64, 48, 3)
    assert not cache.is_cached(spec)
    cache.ensure(spec)
    assert cache.is_cached(spec) and len(list(tmp_path.iterdir())) == 1
    scene = cache.load(spec)
    seq = open_sequence(spec, width=64, height=48)
    assert len(scene) == 3 and scene.size == (64, 48) and scene.spec == spec
    for i in range(3):
        f, g = seq[i], scene.frame(i)
        np.testing.assert_allclose(g.rgb, f.rgb, atol=1e-6)
        np.testing.assert_allclose(g.depth, f.depth, atol=5e-4 + 1e-6)
        np.testing.assert_array_equal(g.labels, f.labels)
        np.testing.assert_array_equal(g.T_world_camera, f.T_world_camera)
        np.testing.assert_array_equal(g.K, f.K)
    assert SceneCache(str(tmp_path), 32, 24, 3).path(spec) != cache.path(spec)  # another size is another scene
    cache.path(spec).write_bytes(b"broken")
    with pytest.raises(DataError, match="cannot read the cached scene"):
        cache.load(spec)
