"""The Gaussian Prediction Model: one RGB-D frame and its pose -> sparse semantic 3D Gaussians.

Pipeline (see DESIGN.md, "The method in one page"):

1. :class:`~gs4.models.backbone.RGBDBackbone` gives encoder and decoder tokens at strides
   4, 8, 16, 32.
2. At the chosen stage s (2 = H/8, 3 = H/16, 4 = H/32; one model serves all three) the
   encoder and decoder tokens of that level are concatenated, projected to F channels (a
   projection per stage) and passed through shared windowed-attention transformer layers
   (:mod:`gs4.models.attention2d`).
3. Shared MLP heads decode each token into (dx, dy, d_depth, d_rgb[3], scale[3], quat[4],
   opacity) and class logits [C]. The centre is the back-projection of the token pixel
   (u + dx, v + dy) at depth z + d_depth with K and ``T_world_camera``; the colour is the
   token's mean pixel colour + d_rgb. The final layer of the geometry head starts at zero,
   so an untrained model reproduces the non-learned baseline of :mod:`gs4.models.baseline`.
4. Each Gaussian keeps its token's final feature f_i [F] for the refinement network.

Tokens whose patch has no valid depth are dropped (no Gaussian). A frame without valid
depth anywhere raises :class:`~gs4.errors.DataError`.

Semantics: a per-token classifier on f_i (not a Mask2Former query head): at stage 2 and
320x240 it adds ~0.1 ms, where a query decoder with masked cross-attention would cost a
large part of the 80 ms budget of a 2-core CPU. At inference the class logits come from a
second pass over the frame at ``semantic_scale`` (half size by default) or at a fixed
``semantic_width``, and with ``semantic_branch`` from a network of their own trained for
semantics only (:class:`SemanticBranch`); see :class:`PredictorConfig`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gs4.config import from_dict
from gs4.data.classes import SCANNET20_CLASSES
from gs4.data.frame import Frame, scale_intrinsics
from gs4.errors import CheckpointError, ConfigError
from gs4.gaussians import Gaussians
from gs4.models.attention2d import LocalAttention2d
from gs4.models.backbone import BackboneConfig, RGBDBackbone, fuse_batchnorm_, simplify_for_inference_
from gs4.models.baseline import STAGES, SUBDIVISIONS, backproject_tokens, frame_tensors, pad_to_multiple, stage_stride, token_base

#: Format version of predictor checkpoints.
CHECKPOINT_VERSION = 1
#: The checkpoint shipped in the repository, loaded by ``load_predictor()``.
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "checkpoints" / "predictor.pt"

# Layout of the geometry head's output channels.
_GEO = {"dxy": slice(0, 2), "dz": slice(2, 3), "drgb": slice(3, 6), "scale": slice(6, 9), "quat": slice(9, 13), "opacity": slice(13, 14)}
_GEO_DIM = 14


#: What a Gaussian cell without valid depth becomes (``PredictorConfig.missing_depth``).
MISSING_DEPTH = ("drop", "far")


@dataclass
class PredictorConfig:
    """Settings of the Gaussian Prediction Model (stored in every checkpoint)."""

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    #: Token feature dimension F (the features f_i handed to the refiner).
    feature_dim: int = 64
    attn_layers: int = 2
    attn_heads: int = 4
    #: Attention window in tokens (window x window).
    window: int = 8
    class_names: list[str] = field(default_factory=lambda: list(SCANNET20_CLASSES))
    stages: list[int] = field(default_factory=lambda: [2, 3, 4])
    #: Initial isotropic radius as a fraction of the token footprint (same as the baseline).
    radius_factor: float = 0.5
    #: Initial opacity (same as the baseline).
    init_opacity: float = 0.9
    #: Largest pixel offset (dx, dy) in units of the token stride.
    max_offset: float = 1.0
    #: Largest depth correction as a fraction of the token depth.
    max_depth_delta: float = 0.25
    #: Gaussians per token side: each token of a stage decodes into subdivide x subdivide
    #: Gaussians on its sub-cells (1 = one Gaussian per token, as in the paper).
    subdivide: int = 1
    #: Inference only (eval mode): the class logits come from a second pass over the frame
    #: resized by this factor, resampled to the full-size Gaussian grid; geometry, colour and
    #: features come from the full-size pass (1 = one pass; training always does one pass,
    #: except with ``semantic_branch``, which always runs at this factor).
    #: The semantic head reads objects better at half size: held-out synthetic, stage 2,
    #: ``benchmarks/predictor.py``: pixel accuracy 76.5 -> 82.1 % and mIoU 36.0 -> 50.0 at
    #: 320x240 (10 scenes); mIoU 15.3 -> 31.5 at 640x480 (3 scenes).
    semantic_scale: float = 0.5
    #: The class logits come from a network of their own (:class:`SemanticBranch`: a
    #: backbone, token projections, attention and class head like the main model's) run on
    #: the frame resized by ``semantic_scale``, in training and inference; the main model's
    #: class head is then unused. The branch starts as a copy of a trained model's semantic
    #: path and is trained for semantics only (``static_configs/train_semantic.yaml``), so
    #: geometry, colour and features stay exactly the main model's.
    semantic_branch: bool = False
    #: Inference only (eval mode): when > 0, the semantic pass runs on the frame resized to
    #: this width (factor min(1, semantic_width / W), in place of ``semantic_scale``), so the
    #: class logits see objects at the size they were trained at whatever the input size.
    #: The shipped branch trained mostly on 160 x 120 frames and has 160: validation seeds
    #: 900000-900005 at 640x480, stage 2: mIoU 30.2 -> 45.1, pixel accuracy 78.6 -> 88.7 %
    #: against the factor 0.5; at 320x240 it is the same pass as 0.5.
    semantic_width: int = 0
    #: Inference only (eval mode), with a semantic branch or pass (``semantic_scale`` < 1): at
    #: these stages (3, 4) every Gaussian cell takes the mean of the stage-2 class logits over
    #: its area instead of the coarser stage's own (their tokens are few: 10 x 8 at stage 3 in
    #: a 160 x 120 pass). Costs the stage-2 attention of the pass in place of that stage's.
    semantic_from_stage2: list[int] = field(default_factory=list)
    #: Inference only (eval mode): added to the class logits, one value per class (empty:
    #: nothing added). A class-balanced training (``loss.class_balance``) sets it to
    #: -log(w_c) of its class weights w: the weighted cross-entropy's optimum is the class
    #: posterior times w_c, so this puts the training pixels' class prior back (logit
    #: adjustment). Shipped checkpoint, held-out synthetic, stage 2, 320x240 (10 scenes):
    #: mIoU 55.9 -> 56.8, pixel accuracy 87.7 -> 88.8 % (docs/training/semantic.md).
    class_logit_bias: list[float] = field(default_factory=list)
    #: Inference only (eval mode): in each frame, a class that is the top class of fewer than
    #: this fraction of the frame's Gaussians is ranked last in every Gaussian of that frame
    #: (its logit set 10 below the Gaussian's lowest), so each Gaussian takes its best class
    #: among those the frame shows enough of (0: off). Specks of a class the frame hardly
    #: shows are mostly errors: a class that is only predicted counts 0 in the mIoU. The
    #: shipped checkpoint has 0.01, chosen on validation seeds 900000-900005 (320x240,
    #: stage 2 / 3 / 4 mIoU 40.5 -> 48.1, 37.9 -> 48.1, 43.9 -> 46.8 with the same mIoU over
    #: the ground-truth classes and pixel accuracy; docs/training/semantic.md, session 12).
    min_class_fraction: float = 0.0
    #: Inference only (eval mode): what a Gaussian cell inside the image with no valid depth
    #: pixel becomes. ``drop``: nothing (a hole, rendered as background). ``far``: one
    #: isotropic Gaussian of the cell's colour at ``far_depth_m`` along the cell's ray,
    #: as wide as the cell's footprint there, at ``init_opacity``. The heads' corrections are
    #: not applied to it: training never supervised cells without depth. It stands for what
    #: the sensor could not measure (a window, sky, a surface beyond the sensor's range),
    #: and lies behind the measured scene, so other views see it only through gaps.
    missing_depth: str = "drop"
    far_depth_m: float = 8.0

    @property
    def num_classes(self) -> int:
        return len(self.class_names)


@dataclass
class PredictionBatch:
    """Per-token predictions of a batch on the token grid of one stage (T = h * w tokens).

    means [B, T, 3] world; log_scales [B, T, 3]; quats [B, T, 4] wxyz (normalised);
    opacity_logits [B, T]; colors [B, T, 3]; sem_logits [B, T, C]; features [B, T, F];
    valid [B, T] bool (tokens that make a Gaussian); measured [B, T] bool (tokens placed from
    valid depth: ``valid`` without the far stand-ins of ``missing_depth="far"``; None = valid);
    grid (h, w); stride S. With a
    subdividing model the "tokens" here are the sub-cells: grid (g h, g w), stride S / g.
    """

    means: torch.Tensor
    log_scales: torch.Tensor
    quats: torch.Tensor
    opacity_logits: torch.Tensor
    colors: torch.Tensor
    sem_logits: torch.Tensor
    features: torch.Tensor
    valid: torch.Tensor
    grid: tuple[int, int]
    stride: int
    measured: torch.Tensor | None = None

    def gaussians(self, b: int, frame_id: int = 0) -> Gaussians:
        """The valid tokens of sample b as the project's container (keeps autograd)."""
        m = self.valid[b]
        n = int(m.sum())
        dev = self.means.device
        return Gaussians(
            means=self.means[b][m],
            log_scales=self.log_scales[b][m],
            quats=self.quats[b][m],
            opacity_logits=self.opacity_logits[b][m],
            colors=self.colors[b][m],
            sem_logits=self.sem_logits[b][m],
            features=self.features[b][m],
            refine_count=torch.zeros(n, dtype=torch.int64, device=dev),
            frame_id=torch.full((n,), int(frame_id), dtype=torch.int64, device=dev),
            measured=self.measured[b][m] if self.measured is not None else None,
        )


class _SemanticPath(nn.Module):
    """What class logits are computed from: an RGB-D backbone, per-stage token projections,
    the windowed attention and the class head. The :class:`Predictor` is one (sharing it
    with geometry); :class:`SemanticBranch` is another, for semantics only."""

    def _build_semantic_path(self, config: PredictorConfig) -> None:
        self.backbone = RGBDBackbone(config.backbone).channels_last_()
        Fd = config.feature_dim
        dec = config.backbone.decoder_dim
        self.token_proj = nn.ModuleDict(
            {str(s): nn.Sequential(nn.Linear(self.backbone.enc_channels[s - 1] + dec, Fd), nn.LayerNorm(Fd)) for s in config.stages}
        )
        self.attention = LocalAttention2d(Fd, config.attn_layers, config.attn_heads, config.window)
        self.sem_head = nn.Sequential(nn.Linear(Fd, Fd), nn.GELU(), nn.Linear(Fd, config.subdivide**2 * config.num_classes))

    def _tokens(self, stage: int, enc: torch.Tensor, dec: torch.Tensor, token_valid: torch.Tensor) -> torch.Tensor:
        """Token features after the local attention: [B, h, w, F] from enc / dec [B, C, h, w]."""
        tokens = torch.cat([enc, dec], dim=1).permute(0, 2, 3, 1)  # [B, h, w, Ce + D]
        return self.attention(self.token_proj[str(stage)](tokens), token_valid)

    def semantic_pass(self, rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, stages: list[int], scale: float) -> dict[int, torch.Tensor]:
        """Class logits per stage from the frame resized by ``scale``, resampled (bilinear) to
        the full-size frame's Gaussian-cell grid: {stage: [B, h, w, C]} with (h, w) the
        padded full-size grid (cells of the padding are zero).

        rgb [B, 3, H, W]; depth [B, 1, H, W]; K [B, 3, 3] of the full-size frame (unpadded).
        """
        H, W = rgb.shape[2:]
        w = max(1, round(W * scale))
        h = max(1, round(H * scale))
        if (w, h) != (W, H):
            f = W // w
            if f > 1 and (w * f, h * f) == (W, H):
                rgb_s = F.avg_pool2d(rgb, f)  # the same as "area" for a whole factor, at a fraction of its cost
            else:
                rgb_s = F.interpolate(rgb, size=(h, w), mode="area")
            depth_s = F.interpolate(depth, size=(h, w), mode="nearest")  # no mixing across depth edges
            K_s = scale_intrinsics(K, (W, H), (w, h))
        else:
            rgb_s, depth_s, K_s = rgb, depth, K
        rgb_s, depth_s = pad_to_multiple(rgb_s, depth_s, 32)
        enc, dec = self.backbone(rgb_s, depth_s, K_s)
        g = self.config.subdivide
        Hp, Wp = H + (-H) % 32, W + (-W) % 32
        out = {}
        for s in stages:
            stride = stage_stride(s) // g
            x = self._tokens(s, enc[s - 1], dec[s - 1], _token_valid(depth_s, s))
            sem = _to_cells(self.sem_head(x), g)  # [B, hp, wp, C] (padded grid of the pass)
            sem = sem[:, : math.ceil(h / stride), : math.ceil(w / stride)].permute(0, 3, 1, 2)
            hr, wr = math.ceil(H / stride), math.ceil(W / stride)  # the full-size cells of the unpadded image
            if sem.shape[2:] != (hr, wr):
                sem = F.interpolate(sem, size=(hr, wr), mode="bilinear", align_corners=False)
            out[s] = F.pad(sem, (0, Wp // stride - wr, 0, Hp // stride - hr)).permute(0, 2, 3, 1)
        return out


class SemanticBranch(_SemanticPath):
    """The class-logit network of a ``semantic_branch`` predictor (see :class:`PredictorConfig`)."""

    def __init__(self, config: PredictorConfig) -> None:
        super().__init__()
        self.config = config
        self._build_semantic_path(config)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, stages: list[int], scale: float) -> dict[int, torch.Tensor]:
        """:meth:`semantic_pass` (so DistributedDataParallel can wrap the branch for its training)."""
        return self.semantic_pass(rgb, depth, K, stages, scale)


class Predictor(_SemanticPath):
    """The Gaussian Prediction Model (see the module docstring)."""

    def __init__(self, config: PredictorConfig) -> None:
        super().__init__()
        for s in config.stages:
            if s not in STAGES:
                raise ConfigError(f"predictor.stages: {s} is not a prediction stage; allowed: {list(STAGES)}")
        if config.subdivide not in SUBDIVISIONS:
            raise ConfigError(f"predictor.subdivide = {config.subdivide}: expected one of {SUBDIVISIONS} Gaussians per token side")
        if not 0.0 < config.semantic_scale <= 1.0:
            raise ConfigError(f"predictor.semantic_scale = {config.semantic_scale}: expected a factor in (0, 1] (1 = one pass)")
        if any(st not in (3, 4) or st not in config.stages for st in config.semantic_from_stage2) or (config.semantic_from_stage2 and 2 not in config.stages):
            raise ConfigError(f"predictor.semantic_from_stage2 = {config.semantic_from_stage2}: expected stages among 3, 4 of a model that predicts at stage 2 too (stages {config.stages})")
        if config.semantic_width < 0:
            raise ConfigError(f"predictor.semantic_width = {config.semantic_width}: expected a width in pixels, or 0 to use semantic_scale")
        if config.feature_dim % config.attn_heads:
            raise ConfigError(f"predictor.feature_dim = {config.feature_dim} must be divisible by attn_heads = {config.attn_heads}")
        check_class_logit_bias(config.class_logit_bias, config.num_classes)
        if config.missing_depth not in MISSING_DEPTH:
            raise ConfigError(f"predictor.missing_depth = {config.missing_depth!r}: expected 'drop' or 'far'")
        if not config.far_depth_m > 0.0:
            raise ConfigError(f"predictor.far_depth_m = {config.far_depth_m}: expected a depth in metres > 0")
        if not 0.0 <= config.min_class_fraction < 1.0:
            raise ConfigError(f"predictor.min_class_fraction = {config.min_class_fraction}: expected a fraction in [0, 1) (0 = off)")
        self.config = config
        self._build_semantic_path(config)
        Fd = config.feature_dim
        self.geo_head = nn.Sequential(nn.Linear(Fd, Fd), nn.GELU(), nn.Linear(Fd, config.subdivide**2 * _GEO_DIM))
        nn.init.zeros_(self.geo_head[-1].weight)
        nn.init.zeros_(self.geo_head[-1].bias)
        self.sem_branch = SemanticBranch(config) if config.semantic_branch else None
        if self.sem_branch is not None:
            self.sem_head.requires_grad_(False)  # unused: the branch gives the class logits
        self.fused = False
        self.runtime = "torch"

    @property
    def num_classes(self) -> int:
        return self.config.num_classes

    @property
    def feature_dim(self) -> int:
        return self.config.feature_dim

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def semantic_factor(self, width: int) -> float:
        """The semantic pass's resize factor for frames ``width`` pixels wide: ``semantic_width``
        / width (at most 1) in eval mode when it is set, else ``semantic_scale``."""
        w = self.config.semantic_width
        if w > 0 and not self.training:
            return min(1.0, w / float(width))
        return self.config.semantic_scale

    # -- tensor level (differentiable; used by training) ------------------------------
    def forward_tensors(self, rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, T_world_camera: torch.Tensor,
                        stage: int | list[int] = 2) -> PredictionBatch | dict[int, PredictionBatch]:
        """Predict per-token Gaussians.

        rgb [B, 3, H, W] in [0, 1]; depth [B, 1, H, W] metres (0 = missing); K [B, 3, 3]
        (OpenCV convention); T_world_camera [B, 4, 4]. ``stage`` an int gives one
        :class:`PredictionBatch`; a list gives ``{stage: PredictionBatch}`` from one
        backbone pass. Images of any size are padded to a multiple of 32 (padding has no
        depth, so it makes no Gaussians). With a semantic branch, and in eval mode with
        ``semantic_scale`` < 1, the class logits come from a second pass over the resized
        frame (see :class:`PredictorConfig`).
        """
        B = rgb.shape[0]
        assert rgb.ndim == 4 and rgb.shape[1] == 3, rgb.shape
        assert depth.shape == (B, 1) + tuple(rgb.shape[2:]), depth.shape
        assert K.shape == (B, 3, 3), K.shape
        assert T_world_camera.shape == (B, 4, 4), T_world_camera.shape
        stages = [stage] if isinstance(stage, int) else list(stage)
        for s in stages:
            if s not in self.config.stages:
                raise ValueError(f"stage {s} is not one this model predicts at; it has {self.config.stages}")
        K = K.to(rgb.dtype)
        T_world_camera = T_world_camera.to(rgb.dtype)
        sem = {}
        scale = self.semantic_factor(rgb.shape[3])
        pooled = [s for s in stages if s in self.config.semantic_from_stage2 and not self.training]
        sem_stages = sorted(set(s for s in stages if s not in pooled) | ({2} if pooled else set()))
        if self.sem_branch is not None:
            sem = self.sem_branch(rgb, depth, K, sem_stages, scale)
        elif scale < 1.0 and not self.training:
            sem = self.semantic_pass(rgb, depth, K, sem_stages, scale)
        if pooled and 2 in sem:
            sem.update({s: pool_cell_logits(sem[2], stage_stride(s) // stage_stride(2), rgb.shape[2:], stage_stride(2) // self.config.subdivide)
                        for s in pooled})
        image_hw = tuple(rgb.shape[2:])
        rgb, depth = pad_to_multiple(rgb, depth, 32)
        enc, dec = self.backbone(rgb, depth, K)
        out = {s: self._decode(s, enc[s - 1], dec[s - 1], rgb, depth, K, T_world_camera, sem.get(s), image_hw) for s in stages}
        return out[stage] if isinstance(stage, int) else out

    def _decode(self, stage: int, enc: torch.Tensor, dec: torch.Tensor, rgb: torch.Tensor, depth: torch.Tensor,
                K: torch.Tensor, T_world_camera: torch.Tensor, sem: torch.Tensor | None = None,
                image_hw: tuple[int, int] | None = None) -> PredictionBatch:
        """One stage's Gaussians from the backbone's tokens; rgb / depth padded, ``image_hw``
        the unpadded (H, W) (None: no padding)."""
        cfg = self.config
        g = cfg.subdivide
        stride = stage_stride(stage) // g  # the Gaussians' cell size in pixels
        base = token_base(rgb, depth, stride)
        B, h, w = base.depth.shape  # the Gaussian grid: g x the token grid
        x = self._tokens(stage, enc, dec, _token_valid(depth, stage))  # [B, h/g, w/g, F]
        geo = _to_cells(self.geo_head(x), g)  # [B, h, w, 14]
        if sem is None:
            sem = _to_cells(self.sem_head(x), g)  # [B, h, w, C]
        if cfg.class_logit_bias and not self.training:
            sem = sem + torch.tensor(cfg.class_logit_bias, device=sem.device, dtype=sem.dtype)
        if cfg.min_class_fraction > 0 and not self.training:
            sem = suppress_rare_classes(sem, base.valid, cfg.min_class_fraction)
        assert sem.shape[1:3] == (h, w), (sem.shape, h, w)  # else the semantic pass's, on this grid
        x = x.repeat_interleave(g, dim=1).repeat_interleave(g, dim=2) if g > 1 else x  # each cell keeps its token's feature
        dxy = torch.tanh(geo[..., _GEO["dxy"]]) * (cfg.max_offset * stride)
        z0 = base.depth
        z = z0 * (1.0 + cfg.max_depth_delta * torch.tanh(geo[..., 2]))
        means = backproject_tokens(base.u + dxy[..., 0], base.v + dxy[..., 1], z, K, T_world_camera)
        fx = K[:, 0, 0, None, None]
        log_r0 = torch.log((cfg.radius_factor * stride * z0.clamp_min(1e-3)) / fx)  # [B, h, w]
        log_scales = log_r0[..., None] + geo[..., _GEO["scale"]]
        q_identity = torch.tensor([1.0, 0.0, 0.0, 0.0], device=x.device, dtype=x.dtype)
        q_cam = geo[..., _GEO["quat"]] + q_identity
        q_cam = q_cam / q_cam.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        quats = _rotate_quats(T_world_camera, q_cam)
        logit0 = math.log(cfg.init_opacity / (1.0 - cfg.init_opacity))
        colors = (base.color + geo[..., _GEO["drgb"]]).clamp(0.0, 1.0)
        opacity_logits = logit0 + geo[..., 13]
        valid = measured = base.valid
        if cfg.missing_depth == "far" and not self.training:
            H, W = image_hw if image_hw is not None else rgb.shape[2:]
            off = (stride - 1) / 2.0
            far = ~base.valid & ((base.v - off) < H) & ((base.u - off) < W)  # [B, h, w], cells of the unpadded image
            if bool(far.any()):
                zf = torch.full_like(z0, cfg.far_depth_m)
                f3 = far[..., None]
                means = torch.where(f3, backproject_tokens(base.u, base.v, zf, K, T_world_camera), means)
                log_far = torch.log((cfg.radius_factor * stride * zf) / fx)
                log_scales = torch.where(f3, log_far[..., None].expand_as(log_scales), log_scales)
                quats = torch.where(f3, q_identity.expand_as(quats), quats)
                colors = torch.where(f3, base.color, colors)
                opacity_logits = torch.where(far, torch.full_like(opacity_logits, logit0), opacity_logits)
                valid = valid | far
        T = h * w
        return PredictionBatch(
            means=means.reshape(B, T, 3),
            log_scales=log_scales.reshape(B, T, 3),
            quats=quats.reshape(B, T, 4),
            opacity_logits=opacity_logits.reshape(B, T),
            colors=colors.reshape(B, T, 3),
            sem_logits=sem.reshape(B, T, -1),
            features=x.reshape(B, T, -1),
            valid=valid.reshape(B, T),
            grid=(h, w),
            stride=stride,
            measured=measured.reshape(B, T),
        )

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, T_world_camera: torch.Tensor,
                stage: int | list[int] = 2) -> PredictionBatch | dict[int, PredictionBatch]:
        """Same as :meth:`forward_tensors` (so DistributedDataParallel can wrap the model)."""
        return self.forward_tensors(rgb, depth, K, T_world_camera, stage)

    def fuse_for_inference(self) -> "Predictor":
        """Fold BatchNorm into the convolutions (in place, eval mode) for faster inference.

        The fused model predicts the same Gaussians; it is for inference only (not for
        training or saving as a checkpoint).
        """
        self.eval()
        for backbone in [self.backbone] + ([self.sem_branch.backbone] if self.sem_branch is not None else []):
            fuse_batchnorm_(backbone)
            simplify_for_inference_(backbone)
        self.fused = True
        return self

    def set_runtime(self, runtime: str = "auto") -> "Predictor":
        """Which library runs the backbones' convolutions at inference (in place).

        ``torch``; ``onnxruntime`` (:mod:`gs4.models.onnx_runtime`: the same outputs up to
        float rounding, about 2-3x faster on CPU); ``auto``: ONNX Runtime when the model is on
        the CPU and ``onnx`` / ``onnxruntime`` are installed, else torch. Training and anything
        under autograd always run in torch. ``self.runtime`` says which one was chosen.
        """
        from gs4.models.onnx_runtime import RUNTIMES, OnnxBackbone, onnxruntime_available

        if runtime not in RUNTIMES:
            raise ConfigError(f"predictor runtime = {runtime!r}: expected one of {list(RUNTIMES)}")
        on_cpu = self.device.type == "cpu"
        if runtime == "onnxruntime" and not on_cpu:
            raise ConfigError(f"predictor runtime = 'onnxruntime' runs on the CPU only; the model is on {self.device}")
        if runtime == "onnxruntime" and not onnxruntime_available():
            raise ConfigError("predictor runtime = 'onnxruntime' needs the onnx and onnxruntime packages (pip install onnx onnxruntime)")
        use = runtime == "onnxruntime" or (runtime == "auto" and on_cpu and onnxruntime_available())
        for backbone in [self.backbone] + ([self.sem_branch.backbone] if self.sem_branch is not None else []):
            backbone.onnx = OnnxBackbone(fallback=runtime == "auto") if use else None
        self.runtime = "onnxruntime" if use else "torch"
        return self

    # -- frame level (inference) -------------------------------------------------------
    @torch.no_grad()
    def predict(self, frame: Frame, stage: int = 2, T_world_camera: np.ndarray | torch.Tensor | None = None) -> Gaussians:
        """Gaussians [N] of one frame in world coordinates (refine_count 0, frame_id = frame.index).

        The pose is ``T_world_camera`` if given, else ``frame.T_world_camera``, else the
        identity. Raises DataError for a frame without valid depth.
        """
        # Switching modes walks every submodule (440 in the shipped model: 7-12 ms for the
        # pair, a sixth of a predict call): only a model left in training mode is switched.
        was_training = self.training
        if was_training:
            self.eval()
        try:
            rgb, depth, K, T = frame_tensors(frame, T_world_camera, self.device)
            batch = self.forward_tensors(rgb, depth, K, T, stage)
        finally:
            if was_training:
                self.train(True)
        return batch.gaussians(0, frame.index)


def pool_cell_logits(sem: torch.Tensor, factor: int, image_size: tuple[int, int], cell: int) -> torch.Tensor:
    """Class logits of a finer cell grid averaged onto a grid ``factor`` times coarser.

    sem: [B, h, w, C] on the padded grid of cells ``cell`` pixels wide, zero beyond the image
    (``image_size`` = (H, W) unpadded); h and w divisible by ``factor``. Returns
    [B, h / factor, w / factor, C]: each coarse cell's mean over its fine cells inside the image
    (zero where it has none).
    """
    assert sem.ndim == 4 and sem.shape[1] % factor == 0 and sem.shape[2] % factor == 0, (sem.shape, factor)
    B, h, w, C = sem.shape
    inside = torch.zeros(1, 1, h, w, dtype=sem.dtype, device=sem.device)
    inside[..., : math.ceil(image_size[0] / cell), : math.ceil(image_size[1] / cell)] = 1.0
    total = F.avg_pool2d(sem.permute(0, 3, 1, 2) * inside, factor)
    share = F.avg_pool2d(inside, factor)
    return (total / share.clamp_min(1e-6) * (share > 0)).permute(0, 2, 3, 1)


def suppress_rare_classes(sem: torch.Tensor, valid: torch.Tensor, fraction: float) -> torch.Tensor:
    """Class logits with each frame's rare classes ranked last.

    sem: [B, h, w, C] class logits; valid: [B, h, w] bool, the cells that become Gaussians.
    A class that is the top class of fewer than ``fraction`` of a frame's valid cells (none
    included) gets, in every cell of that frame, a logit 10 below the cell's lowest. Every
    valid cell then has its top class among the frame's frequent ones (the most frequent
    class always covers at least 1 / C of the cells, so for fraction <= 1 / C there is one).
    """
    assert sem.ndim == 4 and valid.shape == sem.shape[:3], (sem.shape, valid.shape)
    B, h, w, C = sem.shape
    top = F.one_hot(sem.argmax(-1), C) * valid[..., None]  # [B, h, w, C]
    counts = top.sum((1, 2)).to(sem.dtype)  # [B, C]
    n = valid.sum((1, 2)).to(sem.dtype)  # [B]
    rare = counts < fraction * n[:, None]  # [B, C]
    rare &= ~rare.all(1, keepdim=True)  # no class frequent enough (fraction > 1 / C): the frame stays as it is
    low = sem.amin(-1, keepdim=True) - 10.0
    return torch.where(rare[:, None, None, :], low, sem)


def _token_valid(depth: torch.Tensor, stage: int) -> torch.Tensor:
    """[B, h, w] bool: the stage's tokens with valid depth at any of their pixels (so in any
    of their cells). depth [B, 1, H, W] (H, W divisible by the stage stride)."""
    return F.max_pool2d((depth > 0).to(depth.dtype), stage_stride(stage))[:, 0] > 0


def _to_cells(t: torch.Tensor, g: int) -> torch.Tensor:
    """Per-token outputs [B, h, w, g*g*D] (cell-major: channel block r*g + c is sub-cell (r, c)) -> [B, g*h, g*w, D]."""
    if g == 1:
        return t
    B, h, w, C = t.shape
    D = C // (g * g)
    return t.reshape(B, h, w, g, g, D).permute(0, 1, 3, 2, 4, 5).reshape(B, h * g, w * g, D)


def expand_state(state: dict, config: PredictorConfig, target: PredictorConfig) -> dict:
    """A checkpoint's model state (of ``config``) made to fit a model of ``target`` that grows it.

    Three growths keep what the checkpoint predicts, for fine-tuning a trained model:

    - ``subdivide`` 1 -> g: every cell's rows of the geometry and semantic heads' last
      layers start as copies of its token's, so every cell gets its token's corrections
      (starting from the cell's own pixel, colour and depth);
    - ``backbone.depth_geometry`` off -> on: the depth stem's new input channels (height,
      normal) start with zero weights;
    - ``semantic_branch`` off -> on: the branch starts as a copy of the model's semantic
      path (backbone, token projections, attention, class head), so with the same
      ``semantic_scale`` its class logits are the model's own semantic pass's.

    Anything else must already match (see :func:`check_compatible`).
    """
    if config.semantic_branch and not target.semantic_branch:
        raise CheckpointError("a model with a semantic branch cannot be turned into one without it")
    out = dict(state)
    if target.subdivide != config.subdivide:
        if config.subdivide != 1:
            raise CheckpointError(f"only a subdivide=1 model can be expanded into subdivide={target.subdivide} (this one has {config.subdivide})")
        g2 = target.subdivide**2
        for key in ("geo_head.2.weight", "geo_head.2.bias", "sem_head.2.weight", "sem_head.2.bias"):
            out[key] = state[key].repeat(g2, *([1] * (state[key].ndim - 1)))
    if target.backbone.depth_geometry != config.backbone.depth_geometry:
        if config.backbone.depth_geometry:
            raise CheckpointError("a model with backbone.depth_geometry cannot be turned into one without it")
        w = state["backbone.depth_stem.0.weight"]  # [16, 2, 3, 3]
        out["backbone.depth_stem.0.weight"] = torch.cat([w, w.new_zeros((w.shape[0], 4) + tuple(w.shape[2:]))], dim=1)
    if target.semantic_branch and not config.semantic_branch:
        path = ("backbone.", "token_proj.", "attention.", "sem_head.")
        out.update({f"sem_branch.{k}": v.clone() for k, v in out.items() if k.startswith(path)})
    return out


def _rotate_quats(T_world_camera: torch.Tensor, q_cam: torch.Tensor) -> torch.Tensor:
    """Camera-frame rotations q_cam [B, h, w, 4] (wxyz) expressed in the world frame: R_wc * R(q)."""
    from gs4.camera import quat_multiply, rotmat_to_quat

    q_wc = rotmat_to_quat(T_world_camera[:, :3, :3])  # [B, 4]
    return quat_multiply(q_wc[:, None, None, :].expand_as(q_cam), q_cam)


# -- checkpoints ---------------------------------------------------------------------
def check_class_logit_bias(bias: list[float], num_classes: int) -> None:
    """ConfigError unless ``bias`` is empty or holds ``num_classes`` finite values."""
    if bias and (len(bias) != num_classes or not all(math.isfinite(float(b)) for b in bias)):
        raise ConfigError(
            f"predictor.class_logit_bias: expected empty or {num_classes} finite values (one per class), got {len(bias)}: {list(bias)[:4]}..."
        )


def predictor_state(model: Predictor, step: int = 0, half: bool = False) -> dict:
    """The checkpoint dict of a model: model state, config, class names, version, step."""
    if model.fused:
        raise CheckpointError("predictor_state: a BatchNorm-fused (inference) model cannot be saved; save the unfused model")
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    return {
        "model": state,
        "config": asdict(model.config),
        "class_names": list(model.config.class_names),
        "version": CHECKPOINT_VERSION,
        "step": int(step),
    }


def _config_from_checkpoint(ckpt: dict, path: Path) -> PredictorConfig:
    for key in ("model", "config", "class_names", "version"):
        if key not in ckpt:
            raise CheckpointError(f"{path}: not a predictor checkpoint (no '{key}' entry; has {sorted(ckpt)})")
    if ckpt["version"] != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {ckpt['version']}, this code reads version {CHECKPOINT_VERSION}")
    try:
        cfg = from_dict(PredictorConfig, ckpt["config"], f"{path} (config)")
    except ConfigError as exc:
        raise CheckpointError(f"{path}: the stored model config does not fit this code: {exc}") from exc
    # The stored weights replace any pretrained start: do not read the wheel again.
    cfg.backbone.pretrained = "none"
    return cfg


#: Architecture keys added after version-1 checkpoints were first written, with the value a
#: checkpoint without them means (its old behaviour).
_ADDED_KEYS = {"subdivide": 1, "depth_geometry": False, "semantic_branch": False}


def check_compatible(ckpt: dict, path: Path, expect: PredictorConfig | None) -> None:
    """Raise CheckpointError naming what differs between a checkpoint and an expected model config."""
    if expect is None:
        return
    stored = ckpt["config"]
    diffs = []
    if list(ckpt["class_names"]) != list(expect.class_names):
        diffs.append(f"classes: checkpoint has {len(ckpt['class_names'])} {list(ckpt['class_names'])[:4]}..., expected {len(expect.class_names)} {list(expect.class_names)[:4]}...")
    if list(stored.get("stages", [])) != list(expect.stages):
        diffs.append(f"stages: checkpoint has {stored.get('stages')}, expected {list(expect.stages)}")
    for key in ("feature_dim", "attn_layers", "attn_heads", "window", "subdivide"):
        have = stored.get(key, _ADDED_KEYS.get(key))
        if have != getattr(expect, key):
            diffs.append(f"{key}: checkpoint has {have}, expected {getattr(expect, key)}")
    exp_bb = asdict(expect.backbone)
    for key in ("arch", "encoder_blocks", "extra_channels", "decoder_dim", "depth_geometry"):
        have = stored.get("backbone", {}).get(key, _ADDED_KEYS.get(key))
        if have != exp_bb[key]:
            diffs.append(f"backbone.{key}: checkpoint has {have}, expected {exp_bb[key]}")
    if diffs:
        raise CheckpointError(f"{path}: checkpoint does not match the expected model: " + "; ".join(diffs))


def load_state_checked(model: nn.Module, state: dict, path: Path) -> None:
    """Load a state dict, raising CheckpointError that lists missing, unexpected and reshaped keys."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [f"{k}: checkpoint {list(state[k].shape)} vs model {list(own[k].shape)}" for k in own if k in state and state[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        raise CheckpointError(
            f"{path}: weights do not fit the model: {len(missing)} missing (e.g. {missing[:3]}), "
            f"{len(unexpected)} unexpected (e.g. {unexpected[:3]}), {len(shapes)} with other shapes (e.g. {shapes[:3]})"
        )
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})


def read_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint file into a dict (CheckpointError when missing or unreadable)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: predictor checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise CheckpointError(f"{path}: cannot read the checkpoint: {exc}") from exc
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"{path}: expected a checkpoint dict, got {type(ckpt).__name__}")
    return ckpt


def start_from_checkpoint(model: Predictor, checkpoint: str | Path) -> None:
    """Load a checkpoint's weights into ``model`` (in place) to start a training from them.

    The checkpoint must match the model's config except where the model grows it
    (:func:`expand_state`: ``subdivide`` from 1, ``backbone.depth_geometry`` or
    ``semantic_branch`` switched on);
    anything else that differs is a CheckpointError.
    """
    path = Path(checkpoint)
    ckpt = read_checkpoint(path)
    cfg = _config_from_checkpoint(ckpt, path)
    as_stored = dataclasses.replace(model.config, subdivide=cfg.subdivide, semantic_branch=cfg.semantic_branch,
                                    backbone=dataclasses.replace(model.config.backbone, depth_geometry=cfg.backbone.depth_geometry))
    check_compatible(ckpt, path, as_stored)
    load_state_checked(model, expand_state(ckpt["model"], cfg, model.config), path)


def load_predictor(checkpoint: str | Path | None = None, device="cpu", expect: PredictorConfig | None = None,
                   fuse: bool = True, runtime: str = "auto") -> Predictor:
    """The predictor from a checkpoint (default: the shipped ``checkpoints/predictor.pt``), in eval mode.

    ``expect``: a config the checkpoint must match (classes, stages, sizes); a mismatch is a
    CheckpointError saying what differs. ``fuse``: fold BatchNorm into the convolutions
    (same predictions, faster; inference only). ``runtime``: what runs the backbones at
    inference (:meth:`Predictor.set_runtime`; ``auto``: ONNX Runtime on CPU when installed).
    """
    path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT
    ckpt = read_checkpoint(path)
    cfg = _config_from_checkpoint(ckpt, path)
    check_compatible(ckpt, path, expect)
    model = Predictor(cfg)
    load_state_checked(model, ckpt["model"], path)
    model = model.to(device).eval()
    model = model.fuse_for_inference() if fuse else model
    return model.set_runtime(runtime)
