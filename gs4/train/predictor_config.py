"""Settings of a predictor training run (``static_configs/train_*.yaml``, written next to the run as config.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from gs4.config import load_config, parse_overrides, with_overrides
from gs4.data.synthetic.spec import HELD_OUT_SEED_START
from gs4.errors import ConfigError
from gs4.models.inference import InferenceConfig
from gs4.models.predictor import PredictorConfig
from gs4.train.losses import LossWeights
from gs4.train.scenes import SceneCache

#: What a run trains: the whole model, or only the semantic branch of a ``model.semantic_branch`` model.
TRAIN_PARTS = ("all", "semantic_branch")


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
    #: With ``augment``: roll every sample's cameras about their optical axes by an angle
    #: drawn uniformly from [-roll_deg, roll_deg] (:func:`gs4.train.samples.turn_views`).
    #: The synthetic camera paths roll by a few degrees only; a hand-held camera rolls by
    #: tens. 0: no roll.
    roll_deg: float = 0.0
    #: With ``augment``: scale every sample's focal lengths by a factor drawn uniformly from
    #: [1, zoom_max] (the image cropped about the principal point and enlarged): things look
    #: larger than the synthetic cameras show them, as in a close-up. 1: no zoom.
    zoom_max: float = 1.0
    #: Supervision views per sample (the input view + views - 1 nearby views).
    views: int = 3
    min_offset: int = 3
    max_offset: int = 15

    def spec(self, seed: int) -> str:
        """The synthetic sequence of a seed."""
        extra = f",{self.spec_extra}" if self.spec_extra else ""
        return f"synthetic:seed={seed},frames={self.frames_per_scene},width={self.width},height={self.height}{extra}"

    def cache(self) -> SceneCache:
        return SceneCache(self.cache_dir, self.width, self.height, self.frames_per_scene)

    def train_seeds(self) -> list[int]:
        """The training seeds (ConfigError when a training or validation seed is held out, or they overlap)."""
        seeds = list(range(self.first_seed, self.first_seed + self.num_scenes))
        val = self.val_seeds()
        for s in seeds + val:
            if s >= HELD_OUT_SEED_START:
                raise ConfigError(f"data: seed {s} is a held-out evaluation seed (>= {HELD_OUT_SEED_START}); never train or validate on it")
        if set(seeds) & set(val):
            raise ConfigError("data: training and validation seeds overlap")
        return seeds

    def val_seeds(self) -> list[int]:
        return list(range(self.val_first_seed, self.val_first_seed + self.val_scenes))


@dataclass
class CurriculumPhase:
    """``steps`` optimiser steps at ``width`` x ``height``."""

    steps: int = 1000
    width: int = 160
    height: int = 120
    #: Semantic-branch training only: the branch's input scale in this phase (0 = the
    #: inference ``semantic_scale``). A 320x240 frame at scale 1 shows the branch what a
    #: 640x480 frame at 0.5 shows it.
    semantic_scale: float = 0.0


@dataclass
class TrainPredictorConfig:
    """Everything a predictor training run reads."""

    model: PredictorConfig = field(default_factory=PredictorConfig)
    #: The inference settings the exported model carries (validation uses them too); a
    #: class-balanced run sets its ``class_logit_bias`` itself.
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    data: PredictorDataConfig = field(default_factory=PredictorDataConfig)
    loss: LossWeights = field(default_factory=LossWeights)
    curriculum: list[CurriculumPhase] = field(default_factory=lambda: [CurriculumPhase()])
    batch_size: int = 4
    lr: float = 1e-3
    #: Learning-rate factor of the pretrained encoder blocks (0 = frozen: no gradients).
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
    #: depth-geometry inputs are added (:func:`gs4.models.predictor_checkpoint.expand_state`).
    #: Ignored when resuming.
    init_checkpoint: str = ""
    #: What trains: "all" (the whole model) or "semantic_branch" (only the semantic branch
    #: of a ``model.semantic_branch`` model, from ``init_checkpoint``).
    train_part: str = "all"

    def __post_init__(self) -> None:
        if self.train_part not in TRAIN_PARTS:
            raise ConfigError(f"train_part: {self.train_part!r} is not one of {list(TRAIN_PARTS)}")
        for i, p in enumerate(self.curriculum):
            if p.semantic_scale and (self.train_part != "semantic_branch" or not 0.0 < p.semantic_scale <= 1.0):
                raise ConfigError(f"curriculum[{i}].semantic_scale = {p.semantic_scale}: only for train_part semantic_branch, in (0, 1]")
        if self.train_part == "semantic_branch" and not self.model.semantic_branch:
            raise ConfigError("train_part semantic_branch: the model has no branch (set model.semantic_branch: true)")
        if self.backbone_lr_scale < 0.0:
            raise ConfigError(f"backbone_lr_scale = {self.backbone_lr_scale}: expected a factor >= 0 (0 freezes the pretrained blocks)")
        if not 0.0 <= self.data.roll_deg <= 90.0:
            raise ConfigError(f"data.roll_deg = {self.data.roll_deg}: expected a largest roll angle in degrees in [0, 90] (0 = no roll)")
        if not 1.0 <= self.data.zoom_max <= 3.0:
            raise ConfigError(f"data.zoom_max = {self.data.zoom_max}: expected a largest focal-length factor in [1, 3] (1 = no zoom)")
        if not 0.0 <= self.loss.class_balance <= 1.0:
            raise ConfigError(f"loss.class_balance = {self.loss.class_balance}: expected a power in [0, 1] (0 = unweighted)")
        self.inference.check_fits(self.model.num_classes, self.model.stages)

    @property
    def total_steps(self) -> int:
        return sum(p.steps for p in self.curriculum)

    def check_inputs(self) -> None:
        """ConfigError when a run of this config lacks an input it needs (checked when it starts,
        so a config whose starting checkpoint is the output of another run still parses)."""
        if self.train_part == "semantic_branch" and not self.init_checkpoint:
            raise ConfigError("init_checkpoint: train_part semantic_branch starts from a trained predictor; name its checkpoint "
                              "(e.g. --set init_checkpoint=runs/train_semantic/predictor.pt)")
        if self.model.backbone.freeze_stem and self.model.backbone.pretrained == "none":
            raise ConfigError("model.backbone.freeze_stem would freeze random weights: it needs pretrained 'wheel' or 'file' (or set it false)")


def load_train_config(path: str | Path, overrides: list[str] | None = None) -> TrainPredictorConfig:
    """The training config from a YAML file with optional ``key=value`` overrides (YAML values)."""
    cfg = load_config(path, TrainPredictorConfig)
    if overrides:
        cfg = with_overrides(cfg, parse_overrides(overrides))
    return cfg
