"""Training of the Gaussian Prediction Model: ``gs4 train predictor --config static_configs/train_predictor.yaml``.

Data: the built-in synthetic scenes (``open_sequence("synthetic:seed=...")``), training
seeds only (below ``HELD_OUT_SEED_START``). Each scene is rendered once into a cache
folder (``data.cache_dir``; one ``.npz`` per scene) and then read into memory.

A training sample is an input frame i of a scene and M - 1 supervision frames j = i +/- k
(``data.min_offset <= k <= data.max_offset``). The predicted Gaussians of frame i are
rendered at the input view (all pixels) and at the supervision views, masked to the pixels
the input view also sees (:func:`gs4.train.losses.covisibility_mask`), with the loss of
:mod:`gs4.train.losses` (MSE + w_ssim (1 - SSIM) in place of the perceptual term, depth L1,
0.1 x rendered semantic CE, plus a per-token segmentation CE). Every configured stage is
trained in every step (one backbone pass). A resolution curriculum (``curriculum``: phases
of steps at a resolution) scales the paper's 256 -> 480 -> 640 schedule to a CPU.

``train_part: semantic_branch`` trains only the semantic branch of a ``model.semantic_branch``
predictor (:class:`gs4.models.predictor.SemanticBranch`), started from ``init_checkpoint``
(the branch as a copy of its semantic path): the per-cell segmentation CE of the branch's
logits resampled to the full-size cell grid, nothing rendered, every other weight frozen.

Runs: a progress bar, a JSONL log (``log.jsonl``), ``last.pt`` every ``ckpt_every_s``
seconds and at the end (resumed automatically), a validation pass on separate training-
distribution seeds every ``val_every`` steps, the exported model ``predictor.pt`` (fp16) and
``curve.png``. Data-parallel with ``torchrun --nproc_per_node N -m gs4.train.predictor
--config ...`` (gloo on CPU, NCCL on CUDA): every process draws its own samples and the
gradients are averaged by DistributedDataParallel.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from gs4.config import dump_config, load_config, to_dict, with_overrides
from gs4.data.synthetic.spec import HELD_OUT_SEED_START
from gs4.errors import ConfigError, DataError
from gs4.metrics import class_iou, confusion_matrix, miou, psnr
from gs4.models.baseline import BaselinePredictor, stage_stride
from gs4.models.predictor import Predictor, PredictorConfig, predictor_state, start_from_checkpoint
from gs4.train.common import (
    DistInfo,
    MetricsLog,
    all_reduce_mean,
    cleanup_distributed,
    load_checkpoint,
    plot_curves,
    progress,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
    setup_distributed,
)
from gs4.train.losses import (
    LossWeights,
    ViewTargets,
    class_balance_weights,
    covisibility_mask,
    render_views,
    rendering_losses,
    token_label_distribution,
    token_seg_loss,
)


@dataclass
class PredictorDataConfig:
    """Which synthetic scenes to train and validate on, and how samples are drawn."""

    cache_dir: str = ".cache/predictor_scenes"
    first_seed: int = 1
    num_scenes: int = 48
    val_first_seed: int = 900_000
    val_scenes: int = 3
    frames_per_scene: int = 40
    #: Resolution the scenes are generated and cached at (training resizes from it).
    width: int = 320
    height: int = 240
    #: Extra synthetic spec keys, e.g. "noise=1".
    spec_extra: str = "noise=1"
    #: Start training once this many training scenes are cached (0 = all of them) and pick
    #: up the others as they appear (a separate ``--prepare-only`` process can render them).
    min_scenes: int = 0
    #: Steps between looks for newly cached scenes (with min_scenes > 0).
    rescan_every: int = 50
    #: Augment samples: mirror the scene left-right (images flipped, cx and poses mirrored
    #: consistently) with probability 0.5, and jitter brightness / contrast / colour balance
    #: (the same for every view of a sample).
    augment: bool = True
    #: Supervision views per sample (the input view + views - 1 nearby views).
    views: int = 3
    min_offset: int = 3
    max_offset: int = 15


@dataclass
class CurriculumPhase:
    """``steps`` optimiser steps at ``width`` x ``height``."""

    steps: int = 1000
    width: int = 160
    height: int = 120
    #: Semantic-branch training only: the branch's input scale in this phase (0 = the
    #: model's ``semantic_scale``). A 320x240 frame at scale 1 shows the branch what a
    #: 640x480 frame at 0.5 shows it.
    semantic_scale: float = 0.0


@dataclass
class TrainPredictorConfig:
    """Everything a predictor training run reads (written next to the run as config.yaml)."""

    model: PredictorConfig = field(default_factory=PredictorConfig)
    data: PredictorDataConfig = field(default_factory=PredictorDataConfig)
    loss: LossWeights = field(default_factory=LossWeights)
    curriculum: list[CurriculumPhase] = field(default_factory=lambda: [CurriculumPhase()])
    batch_size: int = 4
    lr: float = 1e-3
    #: Learning-rate factor of the pretrained encoder blocks.
    backbone_lr_scale: float = 0.3
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    #: Keep BatchNorm statistics fixed (small CPU batches); affine parameters still train.
    freeze_bn: bool = True
    #: Fraction of the total steps with cosine decay at the end (0 = constant lr).
    decay_fraction: float = 0.3
    warmup_steps: int = 50
    device: str = "cpu"
    threads: int = 2
    seed: int = 0
    out_dir: str = "runs/train_predictor"
    log_every: int = 10
    val_every: int = 200
    ckpt_every_s: float = 180.0
    render_backend: str = "auto"
    #: Start a fresh run from this predictor checkpoint's weights ("" = from the
    #: pretrained backbone). Its architecture must match ``model`` except where ``model``
    #: grows it: a one-per-token checkpoint is expanded into a subdividing model, and
    #: depth-geometry inputs are added (:func:`gs4.models.predictor.expand_state`).
    #: Ignored when resuming.
    init_checkpoint: str = ""
    #: What trains: "all" (the whole model) or "semantic_branch" (only the semantic branch
    #: of a ``model.semantic_branch`` model, from ``init_checkpoint``; see the module docstring).
    train_part: str = "all"

    def __post_init__(self) -> None:
        if self.train_part not in TRAIN_PARTS:
            raise ConfigError(f"train_part: {self.train_part!r} is not one of {list(TRAIN_PARTS)}")
        for i, p in enumerate(self.curriculum):
            if p.semantic_scale and (self.train_part != "semantic_branch" or not 0.0 < p.semantic_scale <= 1.0):
                raise ConfigError(f"curriculum[{i}].semantic_scale = {p.semantic_scale}: only for train_part semantic_branch, in (0, 1]")
        if self.train_part == "semantic_branch":
            if not self.model.semantic_branch:
                raise ConfigError("train_part semantic_branch: the model has no branch (set model.semantic_branch: true)")
            if not self.init_checkpoint:
                raise ConfigError("train_part semantic_branch: init_checkpoint must name the trained predictor it starts from")
        if not 0.0 <= self.loss.class_balance <= 1.0:
            raise ConfigError(f"loss.class_balance = {self.loss.class_balance}: expected a power in [0, 1] (0 = unweighted)")

    @property
    def total_steps(self) -> int:
        return sum(p.steps for p in self.curriculum)


TRAIN_PARTS = ("all", "semantic_branch")


# -- scene cache ------------------------------------------------------------------------
@dataclass
class Scene:
    """One cached synthetic scene: F frames at the cache resolution.

    rgb [F, H, W, 3] uint8; depth [F, H, W] uint16 millimetres; labels [F, H, W] uint8;
    K [3, 3] float64; T_world_camera [F, 4, 4] float64.
    """

    seed: int
    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray

    def __len__(self) -> int:
        return int(self.rgb.shape[0])


def scene_spec(seed: int, cfg: PredictorDataConfig) -> str:
    extra = f",{cfg.spec_extra}" if cfg.spec_extra else ""
    return f"synthetic:seed={seed},frames={cfg.frames_per_scene},width={cfg.width},height={cfg.height}{extra}"


def scene_path(seed: int, cfg: PredictorDataConfig) -> Path:
    tag = f"{cfg.width}x{cfg.height}_f{cfg.frames_per_scene}_{cfg.spec_extra.replace('=', '').replace(',', '_') or 'default'}"
    return Path(cfg.cache_dir) / tag / f"seed{seed:07d}.npz"


def build_scene(seed: int, cfg: PredictorDataConfig) -> Path:
    """Render one synthetic scene into the cache (temporary file + rename); returns its path."""
    from gs4.data import open_sequence

    path = scene_path(seed, cfg)
    if path.is_file():
        return path
    seq = open_sequence(scene_spec(seed, cfg))
    frames = list(seq)
    if any(f.T_world_camera is None or f.labels is None for f in frames):
        raise DataError(f"{scene_spec(seed, cfg)}: training needs poses and labels on every frame")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(
        tmp,
        rgb=np.stack([np.round(f.rgb * 255).astype(np.uint8) for f in frames]),
        depth=np.stack([np.clip(np.round(f.depth * 1000), 0, 65535).astype(np.uint16) for f in frames]),
        labels=np.stack([np.clip(f.labels, 0, 255).astype(np.uint8) for f in frames]),
        K=frames[0].K,
        T_world_camera=np.stack([f.T_world_camera for f in frames]),
    )
    tmp.replace(path)
    return path


def load_scene(path: Path, seed: int) -> Scene:
    try:
        with np.load(path) as z:
            return Scene(seed, z["rgb"], z["depth"], z["labels"], z["K"], z["T_world_camera"])
    except (OSError, KeyError, ValueError) as exc:
        raise DataError(f"{path}: cannot read the cached scene (delete it to rebuild): {exc}") from exc


def train_seeds(cfg: PredictorDataConfig) -> list[int]:
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.num_scenes))
    val = list(range(cfg.val_first_seed, cfg.val_first_seed + cfg.val_scenes))
    for s in seeds + val:
        if s >= HELD_OUT_SEED_START:
            raise ConfigError(f"data: seed {s} is a held-out evaluation seed (>= {HELD_OUT_SEED_START}); never train or validate on it")
    if set(seeds) & set(val):
        raise ConfigError("data: training and validation seeds overlap")
    return seeds


def prepare_scenes(seeds: list[int], cfg: PredictorDataConfig, show: bool = True) -> list[Path]:
    from tqdm import tqdm

    return [build_scene(s, cfg) for s in tqdm(seeds, desc="scenes", disable=not show)]


# -- samples ----------------------------------------------------------------------------
def scene_class_counts(scenes: list[Scene], num_classes: int) -> torch.Tensor:
    """Labelled pixels with valid depth per class over every frame of the scenes: [C] int64
    (the counts behind ``loss.class_balance``; label 255 and labels >= C are not counted)."""
    counts = np.zeros(num_classes, np.int64)
    for sc in scenes:
        lab = sc.labels[sc.depth > 0]
        counts += np.bincount(lab[lab < num_classes], minlength=num_classes)[:num_classes]
    return torch.from_numpy(counts)


def resize_views(scene: Scene, idx: list[int], width: int, height: int) -> tuple[np.ndarray, ...]:
    """Frames idx of a scene at width x height: rgb [V,H,W,3] float32, depth [V,H,W] metres, labels [V,H,W] int64, K [3,3]."""
    from gs4.data.frame import scale_intrinsics

    H0, W0 = scene.rgb.shape[1:3]
    rgb, depth, labels = [], [], []
    for i in idx:
        r = scene.rgb[i].astype(np.float32) / 255.0
        d = scene.depth[i].astype(np.float32) / 1000.0
        lab = scene.labels[i]
        if (width, height) != (W0, H0):
            r = cv2.resize(r, (width, height), interpolation=cv2.INTER_AREA)
            d = cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST)
            lab = cv2.resize(lab, (width, height), interpolation=cv2.INTER_NEAREST)
        rgb.append(r)
        depth.append(d)
        labels.append(lab.astype(np.int64))
    K = scale_intrinsics(scene.K, (W0, H0), (width, height))
    return np.stack(rgb), np.stack(depth), np.stack(labels), K


def augment_views(rgb: np.ndarray, depth: np.ndarray, labels: np.ndarray, K: np.ndarray, T: np.ndarray,
                  rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Mirror and colour-jitter the views of one sample consistently.

    rgb [V,H,W,3]; depth, labels [V,H,W]; K [3,3]; T [V,4,4] T_world_camera. Mirroring flips
    every image left-right, sets cx' = W - 1 - cx and conjugates the poses with
    S = diag(-1, 1, 1, 1) (the mirrored scene seen by mirrored cameras: still rigid poses).
    """
    if rng.random() < 0.5:
        W = rgb.shape[2]
        rgb, depth, labels = rgb[:, :, ::-1], depth[:, :, ::-1], labels[:, :, ::-1]
        K = K.copy()
        K[0, 2] = W - 1 - K[0, 2]
        S = np.diag([-1.0, 1.0, 1.0, 1.0])
        T = S @ T @ S
    gain = rng.uniform(0.75, 1.25) * rng.uniform(0.9, 1.1, size=3)
    contrast = rng.uniform(0.8, 1.2)
    mean = rgb.mean(axis=(0, 1, 2), keepdims=True)
    rgb = np.clip((rgb - mean) * contrast + mean, 0.0, 1.0) * gain
    return (np.ascontiguousarray(np.clip(rgb, 0.0, 1.0), dtype=np.float32), np.ascontiguousarray(depth),
            np.ascontiguousarray(labels), K, np.ascontiguousarray(T))


@dataclass
class Batch:
    """B samples: input frames and each sample's supervision views (views[b] is a ViewTargets)."""

    rgb: torch.Tensor  # [B, 3, H, W]
    depth: torch.Tensor  # [B, 1, H, W]
    labels: torch.Tensor  # [B, H, W]
    K: torch.Tensor  # [B, 3, 3]
    T_world_camera: torch.Tensor  # [B, 4, 4]
    views: list[ViewTargets]


def draw_batch(scenes: list[Scene], cfg: PredictorDataConfig, batch_size: int, width: int, height: int,
               rng: np.random.Generator) -> Batch:
    """Draw B random samples (input frame + views - 1 nearby supervision frames each)."""
    ins, views = [], []
    for _ in range(batch_size):
        scene = scenes[int(rng.integers(len(scenes)))]
        n = len(scene)
        i = int(rng.integers(n))
        idx = [i]
        for _ in range(cfg.views - 1):
            for _try in range(20):
                k = int(rng.integers(cfg.min_offset, cfg.max_offset + 1)) * (1 if rng.random() < 0.5 else -1)
                if 0 <= i + k < n:
                    break
            else:
                k = 0
            idx.append(min(max(i + k, 0), n - 1))
        rgb, depth, labels, K = resize_views(scene, idx, width, height)
        T = scene.T_world_camera[idx]
        if cfg.augment:
            rgb, depth, labels, K, T = augment_views(rgb, depth, labels, K, T, rng)
        rgb_t, depth_t, lab_t = torch.from_numpy(rgb), torch.from_numpy(depth), torch.from_numpy(labels)
        K_t = torch.from_numpy(K).float()
        T_t = torch.from_numpy(T).float()
        mask = torch.ones_like(depth_t, dtype=torch.bool)
        for v in range(1, len(idx)):
            mask[v] = covisibility_mask(depth_t[v], K_t, T_t[v], depth_t[0], K_t, T_t[0])
        views.append(ViewTargets(rgb_t, depth_t, lab_t, mask, K_t[None].expand(len(idx), 3, 3).contiguous(), T_t))
        ins.append((rgb_t[0], depth_t[0], lab_t[0], K_t, T_t[0]))
    return Batch(
        rgb=torch.stack([x[0] for x in ins]).permute(0, 3, 1, 2).contiguous(),
        depth=torch.stack([x[1] for x in ins])[:, None],
        labels=torch.stack([x[2] for x in ins]),
        K=torch.stack([x[3] for x in ins]),
        T_world_camera=torch.stack([x[4] for x in ins]),
        views=views,
    )


def batch_loss(model: nn.Module, batch: Batch, stages: list[int], weights: LossWeights, backend: str,
               class_weights: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Loss of one batch over every stage (means over samples and stages); class_weights [C]
    or None weigh the segmentation CE (:func:`gs4.train.losses.class_balance_weights`)."""
    net = model.module if hasattr(model, "module") else model
    preds = model(batch.rgb, batch.depth, batch.K, batch.T_world_camera, stages)
    terms: dict[str, torch.Tensor] = {}
    B = batch.rgb.shape[0]
    H, W = batch.labels.shape[1:]
    for s, pred in preds.items():
        stride = pred.stride  # the Gaussians' cell size (the token stride / subdivide)
        ph, pw = (-H) % 32, (-W) % 32
        labels = torch.nn.functional.pad(batch.labels, (0, pw, 0, ph), value=255)
        target = token_label_distribution(labels, stride, net.num_classes).reshape(B, -1, net.num_classes)
        seg = token_seg_loss(pred.sem_logits, target, pred.valid, class_weights)
        parts = []
        for b in range(B):
            m = pred.valid[b]
            lt = rendering_losses(
                pred.means[b][m], pred.quats[b][m], torch.exp(pred.log_scales[b][m]), torch.sigmoid(pred.opacity_logits[b][m]),
                pred.colors[b][m], pred.sem_logits[b][m], batch.views[b], weights, backend,
            )
            parts.append(lt)
        for key in parts[0]:
            val = torch.stack([p[key] for p in parts]).mean() / len(preds)
            terms[key] = terms.get(key, 0.0) + val
        terms["token_seg"] = terms.get("token_seg", 0.0) + seg / len(preds)
        terms[f"total_s{s}"] = torch.stack([p["total"] for p in parts]).mean().detach() + weights.token_seg * seg.detach()
    terms["total"] = terms["total"] + weights.token_seg * terms["token_seg"]
    return terms


def semantic_branch_loss(branch: nn.Module, batch: Batch, stages: list[int], scale: float, weights: LossWeights,
                         class_weights: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Segmentation loss of a semantic branch (``train_part: semantic_branch``): the soft CE of
    its logits on the full-size Gaussian-cell grid (what inference resamples them to) against
    each cell's label fractions (class-weighted by class_weights [C] when given), over the
    cells with valid depth (the ones that get a Gaussian); mean over stages."""
    net = branch.module if hasattr(branch, "module") else branch
    sem = branch(batch.rgb, batch.depth, batch.K, stages, scale)
    B, H, W = batch.labels.shape
    ph, pw = (-H) % 32, (-W) % 32
    labels = torch.nn.functional.pad(batch.labels, (0, pw, 0, ph), value=255)
    depth = torch.nn.functional.pad(batch.depth, (0, pw, 0, ph))
    C = net.config.num_classes
    seg = 0.0
    for s in stages:
        stride = stage_stride(s) // net.config.subdivide
        target = token_label_distribution(labels, stride, C).reshape(B, -1, C)
        valid = torch.nn.functional.max_pool2d((depth > 0).float(), stride)[:, 0].reshape(B, -1) > 0
        seg = seg + token_seg_loss(sem[s].reshape(B, -1, C), target, valid, class_weights) / len(stages)
    return {"token_seg": seg, "total": weights.token_seg * seg}


# -- evaluation ---------------------------------------------------------------------------
@torch.no_grad()
def evaluate_frames(predictor, frames: list, stage: int, offset: int, backend: str = "auto",
                    confusion_out: list | None = None) -> dict[str, float]:
    """Rendering metrics of single-frame predictions.

    ``predictor``: a :class:`Predictor` or :class:`BaselinePredictor` (anything with
    ``predict(frame, stage)``). ``frames``: list of (input Frame, novel Frame or None)
    pairs at the same resolution. Returns the means over pairs of psnr_in, depth_l1_in_cm,
    psnr_novel, depth_l1_novel_cm (co-visible pixels of the novel view) and gaussians (per
    frame), and where labels exist, from the rendered semantics at the input view pooled over
    all frames: miou_in (classes in the ground truth or the prediction; a class only
    predicted counts 0), miou_gt_in (classes in the ground truth only) and pixel_acc_in.
    ``confusion_out``, when a list, receives that pooled confusion matrix [C, C] (rows = ground truth).
    """
    sums: dict[str, list[float]] = {}
    conf = None
    for frame, novel in frames:
        g = predictor.predict(frame, stage=stage)
        views = [frame] + ([novel] if novel is not None else [])
        K = torch.stack([torch.from_numpy(f.K).float() for f in views])
        T = torch.stack([torch.from_numpy(f.T_world_camera if f.T_world_camera is not None else np.eye(4)).float() for f in views])
        sem = g.sem_logits if frame.labels is not None else g.sem_logits[:, :0]
        feats = torch.cat([g.colors, sem], dim=-1)
        out, _alpha, depth = render_views(g.means, g.quats, g.scales, g.opacities, feats, K, T, frame.width, frame.height, backend)
        rgb = out[..., :3].clamp(0, 1)
        for v, f in enumerate(views):
            gt = torch.from_numpy(f.rgb)
            gd = torch.from_numpy(f.depth)
            if v == 0:
                mask = torch.ones_like(gd, dtype=torch.bool)
                tag = "in"
            else:
                mask = covisibility_mask(gd, K[1], T[1], torch.from_numpy(frame.depth), K[0], T[0])
                tag = "novel"
                if int(mask.sum()) < 100:
                    continue
            sums.setdefault(f"psnr_{tag}", []).append(float(psnr(rgb[v], gt, mask)))
            dm = mask & (gd > 0)
            sums.setdefault(f"depth_l1_{tag}_cm", []).append(float((depth[v][dm] - gd[dm]).abs().mean() * 100) if dm.any() else float("nan"))
        if frame.labels is not None and sem.shape[1] > 0:
            pred_lab = out[0, ..., 3:].argmax(-1)
            c = confusion_matrix(pred_lab, torch.from_numpy(frame.labels), sem.shape[1])
            conf = c if conf is None else conf + c
        sums.setdefault("gaussians", []).append(float(len(g)))
    res = {k: float(np.nanmean(v)) for k, v in sums.items()}
    if conf is not None:
        if confusion_out is not None:
            confusion_out.append(conf)
        res["miou_in"] = float(miou(conf)) * 100.0
        gt_classes = conf.sum(dim=1) > 0
        res["miou_gt_in"] = float(class_iou(conf)[gt_classes].mean()) * 100.0 if bool(gt_classes.any()) else float("nan")
        res["pixel_acc_in"] = float(conf.diagonal().sum()) / max(1, int(conf.sum())) * 100.0
    return res


def scene_frame_pairs(scene: Scene, width: int, height: int, offset: int, step: int = 5) -> list:
    """(input, novel) Frame pairs of a cached scene: every ``step``-th frame and the frame ``offset`` later."""
    from gs4.data.frame import Frame

    pairs = []
    for i in range(0, len(scene) - offset, step):
        rgb, depth, labels, K = resize_views(scene, [i, i + offset], width, height)
        fr = [Frame(rgb[v], depth[v], K, scene.T_world_camera[j], labels[v], index=j) for v, j in enumerate([i, i + offset])]
        pairs.append((fr[0], fr[1]))
    return pairs


# -- the loop ------------------------------------------------------------------------------
def _param_groups(model: nn.Module, cfg: TrainPredictorConfig) -> list[dict]:
    """The trainable parameters of a Predictor or SemanticBranch: the pretrained encoder blocks
    (at ``backbone_lr_scale``) and the rest."""
    pre, rest = [], []
    pretrained = cfg.model.backbone.pretrained != "none"
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        is_pre = pretrained and (name.startswith("backbone.stem.") or (name.startswith("backbone.stages.") and _is_pretrained_stage(model, name)))
        (pre if is_pre else rest).append(p)
    groups = [{"params": rest, "lr_scale": 1.0}]
    if pre:
        groups.append({"params": pre, "lr_scale": cfg.backbone_lr_scale})
    return groups


def _is_pretrained_stage(model: nn.Module, name: str) -> bool:
    """Whether a parameter of backbone.stages belongs to a block taken from the pretrained net."""
    parts = name.split(".")
    stage = model.backbone.stages[int(parts[2])]
    block = stage[int(parts[3])]
    return block.__class__.__name__ == "MBConvBlock"


def _lr_at(step: int, cfg: TrainPredictorConfig) -> float:
    total = cfg.total_steps
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    start = int(total * (1.0 - cfg.decay_fraction))
    if cfg.decay_fraction <= 0 or step < start:
        return cfg.lr
    t = (step - start) / max(1, total - start)
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t)))


def _phase_at(step: int, cfg: TrainPredictorConfig) -> CurriculumPhase:
    acc = 0
    for p in cfg.curriculum:
        acc += p.steps
        if step < acc:
            return p
    return cfg.curriculum[-1]


def _set_train_mode(model: nn.Module, freeze_bn: bool) -> None:
    model.train()
    if freeze_bn:
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eval()


def train(cfg: TrainPredictorConfig, resume: bool = True, max_minutes: float | None = None, info: DistInfo | None = None) -> Path:
    """Run (or resume) a training; returns the run folder. See the module docstring."""
    info = info or setup_distributed(cfg.device)
    if cfg.model.backbone.freeze_stem and cfg.model.backbone.pretrained == "none":
        raise ConfigError("model.backbone.freeze_stem would freeze random weights: it needs pretrained 'wheel' or 'file' (or set it false)")
    torch.set_num_threads(max(1, cfg.threads))
    out = Path(cfg.out_dir)
    seeds = train_seeds(cfg.data)
    val_seeds = list(range(cfg.data.val_first_seed, cfg.data.val_first_seed + cfg.data.val_scenes))
    if info.is_main:
        out.mkdir(parents=True, exist_ok=True)
        dump_config(cfg, out / "config.yaml")
        if cfg.data.min_scenes > 0:
            have = [s for s in seeds if scene_path(s, cfg.data).is_file()]
            need = [s for s in seeds if s not in have][: max(0, cfg.data.min_scenes - len(have))]
            prepare_scenes(val_seeds + need, cfg.data)
        else:
            prepare_scenes(seeds + val_seeds, cfg.data)
    if info.distributed:
        torch.distributed.barrier()
    loaded: dict[int, Scene] = {}

    def refresh_scenes() -> list[Scene]:
        for s in seeds:
            if s not in loaded and scene_path(s, cfg.data).is_file():
                loaded[s] = load_scene(scene_path(s, cfg.data), s)
        return [loaded[s] for s in seeds if s in loaded]

    scenes = refresh_scenes()
    val_scenes = [load_scene(scene_path(s, cfg.data), s) for s in val_seeds]

    seed_everything(cfg.seed + 1000 * info.rank)
    model = Predictor(cfg.model).to(info.device)
    if cfg.init_checkpoint and not (resume and (out / "last.pt").is_file()):
        start_from_checkpoint(model, cfg.init_checkpoint)
    branch_only = cfg.train_part == "semantic_branch"
    trained: nn.Module = model
    if branch_only:
        for name, p in model.named_parameters():
            if not name.startswith("sem_branch."):
                p.requires_grad_(False)
        trained = model.sem_branch
    groups = _param_groups(trained, cfg)
    opt = torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    step = 0
    log = MetricsLog(out / "log.jsonl", enabled=info.is_main)
    last = out / "last.pt"
    rng = np.random.default_rng(cfg.seed + 7919 * info.rank)
    state: dict = {}  # last.pt's contents when resuming
    if resume and last.is_file():
        state = load_checkpoint(last)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step = int(state["step"])
        if "rng" in state and info.rank < len(state["rng"]):
            set_rng_state(state["rng"][info.rank]["torch_etc"])
            rng.bit_generator.state = state["rng"][info.rank]["numpy_gen"]
        log.truncate_after(step)
    class_weights = None
    if cfg.loss.class_balance > 0.0:
        # from the scenes loaded at the start (kept in the checkpoint, so a resumed run reuses them)
        if "class_weights" in state:
            class_weights = state["class_weights"]
        else:
            class_weights = class_balance_weights(scene_class_counts(scenes, cfg.model.num_classes), cfg.loss.class_balance)
            if info.is_main:
                log.write({"step": step, "split": "class_weights", "weights": [round(float(w), 4) for w in class_weights]})
        class_weights = class_weights.to(info.device)
        # logit adjustment at inference (validation rows and the exported model included)
        model.config.class_logit_bias = [round(float(b), 6) for b in -torch.log(class_weights.cpu())]
    ddp_model: nn.Module = trained
    if info.distributed:
        ddp_model = nn.parallel.DistributedDataParallel(trained, device_ids=[info.device.index] if info.device.type == "cuda" else None)

    def save(path: Path) -> None:
        rng_all = [{"torch_etc": rng_state(), "numpy_gen": rng.bit_generator.state}]
        if info.distributed:
            gathered: list = [None] * info.world_size
            torch.distributed.all_gather_object(gathered, rng_all[0])
            rng_all = gathered
        if info.is_main:
            ckpt = {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step, "rng": rng_all, "config": to_dict(cfg)}
            if class_weights is not None:
                ckpt["class_weights"] = class_weights.cpu()
            save_checkpoint(path, ckpt)

    t_start = time.monotonic()
    t_ckpt = time.monotonic()
    bar = progress(cfg.total_steps, step, info, "train predictor")
    stages = list(cfg.model.stages)
    while step < cfg.total_steps:
        if cfg.data.min_scenes > 0 and step % cfg.data.rescan_every == 0:
            scenes = refresh_scenes()
        phase = _phase_at(step, cfg)
        lr = _lr_at(step, cfg)
        for g in opt.param_groups:
            g["lr"] = lr * g.get("lr_scale", 1.0)
        _set_train_mode(model, cfg.freeze_bn)
        t0 = time.perf_counter()
        batch = draw_batch(scenes, cfg.data, cfg.batch_size, phase.width, phase.height, rng)
        t_data = time.perf_counter() - t0
        sem_scale = phase.semantic_scale or cfg.model.semantic_scale  # the branch's input scale this phase
        if branch_only:
            terms = semantic_branch_loss(ddp_model, batch, stages, sem_scale, cfg.loss, class_weights)
        else:
            terms = batch_loss(ddp_model, batch, stages, cfg.loss, cfg.render_backend, class_weights)
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        gnorm = float(nn.utils.clip_grad_norm_(trained.parameters(), cfg.grad_clip))
        opt.step()
        step += 1
        dt = time.perf_counter() - t0
        bar.update(1)
        if step % cfg.log_every == 0 or step == 1:
            rec = {k: float(v.detach()) if torch.is_tensor(v) else float(v) for k, v in terms.items()}
            rec = all_reduce_mean(rec, info)
            rec.update({"step": step, "split": "train", "lr": lr, "grad_norm": gnorm, "res": f"{phase.width}x{phase.height}",
                        "sec_per_step": dt, "sec_data": t_data, "scenes": len(scenes), "wall_min": (time.monotonic() - t_start) / 60})
            if branch_only:
                rec["semantic_scale"] = sem_scale
            log.write(rec)
            bar.set_postfix(loss=f"{rec['total']:.4f}", **({"seg": f"{rec['token_seg']:.4f}"} if branch_only else
                                                        {"mse": f"{rec['rgb_mse']:.4f}", "d": f"{rec['depth_l1']:.3f}"}))
        if info.is_main and (step % cfg.val_every == 0 or step == cfg.total_steps):
            model.eval()
            rec = {"step": step, "split": "val"}
            for s in stages:
                pairs = [p for sc in val_scenes for p in scene_frame_pairs(sc, phase.width, phase.height, 12, step=8)]
                ev = evaluate_frames(model, pairs, s, 12, cfg.render_backend)
                rec.update({f"{k}_s{s}": v for k, v in ev.items()})
            log.write(rec)
        stop = max_minutes is not None and (time.monotonic() - t_start) / 60 >= max_minutes
        if info.distributed:
            flag = torch.tensor([1.0 if stop else 0.0])
            torch.distributed.broadcast(flag, 0)
            stop = bool(flag.item())
        if time.monotonic() - t_ckpt >= cfg.ckpt_every_s or step == cfg.total_steps or stop:
            save(last)
            t_ckpt = time.monotonic()
            if info.is_main:
                save_checkpoint(out / "predictor.pt", predictor_state(model, step, half=True))
                keys = (("token_seg", "miou_in_s2", "miou_gt_in_s2", "pixel_acc_in_s2") if branch_only else
                        ("total", "rgb_mse", "depth_l1", "token_seg", "psnr_in_s2", "miou_in_s2"))
                plot_curves(log.read(), out / "curve.png", keys, title=f"predictor training ({out.name})")
        if stop:
            break
    bar.close()
    if info.distributed:
        torch.distributed.barrier()
    return out


def load_train_config(path: str | Path, overrides: list[str] | None = None) -> TrainPredictorConfig:
    """The training config from a YAML file with optional ``key=value`` overrides (YAML values)."""
    import yaml

    cfg = load_config(path, TrainPredictorConfig)
    if overrides:
        pairs = {}
        for item in overrides:
            if "=" not in item:
                raise ConfigError(f"override {item!r}: expected KEY=VALUE (e.g. batch_size=2)")
            k, v = item.split("=", 1)
            pairs[k] = yaml.safe_load(v)
        cfg = with_overrides(cfg, pairs)
    return cfg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``gs4 train predictor``."""
    parser.add_argument("--config", default="train_predictor.yaml", help="training config (YAML; default static_configs/train_predictor.yaml)")
    parser.add_argument("--out", default=None, help="run folder (overrides out_dir)")
    parser.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE",
                        help="config overrides, e.g. --set batch_size=2 data.num_scenes=8 (repeatable)")
    parser.add_argument("--no-resume", action="store_true", help="start afresh even when the run folder has last.pt")
    parser.add_argument("--max-minutes", type=float, default=None, help="stop (with a checkpoint) after this many minutes")
    parser.add_argument("--prepare-only", action="store_true", help="only render the training / validation scenes into the cache")


def run(args: argparse.Namespace) -> int:
    """``gs4 train predictor``: returns the exit code."""
    overrides = list(args.set or [])
    if args.out:
        overrides.append(f"out_dir={args.out}")
    cfg = load_train_config(args.config, overrides)
    if args.prepare_only:
        seeds = train_seeds(cfg.data)
        val = list(range(cfg.data.val_first_seed, cfg.data.val_first_seed + cfg.data.val_scenes))
        prepare_scenes(val + seeds, cfg.data)
        return 0
    info = setup_distributed(cfg.device)
    try:
        out = train(cfg, resume=not args.no_resume, max_minutes=args.max_minutes, info=info)
    finally:
        cleanup_distributed()
    if info.is_main:
        print(f"predictor training: run folder {out} (exported model: {out / 'predictor.pt'})")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gs4 train predictor", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
