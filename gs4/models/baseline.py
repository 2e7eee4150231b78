"""Per-token inputs shared by the learned predictor, and the non-learned baseline predictor.

A token at prediction stage s covers an ``S x S`` patch of pixels, S = 2^(s+1) (stage 2 ->
8). Its *pixel* is the patch centre (OpenCV convention: pixel u's centre is at u, so the
patch j covers u = jS .. jS+S-1 and its centre is jS + (S-1)/2). Its colour is the patch's
mean colour (the image downsampled by S with area averaging) and its depth the mean of the
patch's valid depth pixels. A token none of whose pixels has valid depth gets no Gaussian:
the map should not get Gaussians made up where the sensor saw nothing.

The baseline ("one isotropic Gaussian per token at its back-projected pixel with the
pixel's colour, radius from the pixel footprint, opacity 0.9") puts one Gaussian at the
back-projected token pixel, with the token colour, isotropic standard deviation
``radius_factor * S * z / fx`` (the patch footprint at depth z, times the factor) and
opacity 0.9. The default factor 0.7 is the best of 0.35 / 0.5 / 0.7 / 1.0 on the validation
scenes (seeds 900000-900002, training distribution; stage 2, 320x240: 18.7 / 25.4 / 26.8 /
25.0 dB at the input view), so the learned model is compared with the strongest variant.
The learned predictor starts from these values (with its own ``radius_factor``) and
predicts corrections, so an untrained predictor renders what the baseline renders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from gs4.data.frame import Frame
from gs4.errors import DataError
from gs4.gaussians import Gaussians

STAGES = (2, 3, 4)
#: Allowed Gaussians per token side (``subdivide``) of the predictors.
SUBDIVISIONS = (1, 2, 4)


def stage_stride(stage: int) -> int:
    """Pixel stride of a prediction stage (2 -> 8, 3 -> 16, 4 -> 32)."""
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    return 2 ** (stage + 1)


@dataclass
class TokenBase:
    """What the image itself says about each token, on the token grid [B, h, w].

    color [B, h, w, 3]; depth [B, h, w] metres (0 where invalid); valid [B, h, w] bool;
    u, v [h, w] token-centre pixel coordinates; stride S.
    """

    color: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor
    u: torch.Tensor
    v: torch.Tensor
    stride: int


def token_base(rgb: torch.Tensor, depth: torch.Tensor, stride: int) -> TokenBase:
    """Token colours, depths and validity from an image whose H and W are divisible by ``stride``.

    rgb [B, 3, H, W] in [0, 1]; depth [B, 1, H, W] metres, 0 = missing.
    """
    assert rgb.ndim == 4 and rgb.shape[1] == 3, rgb.shape
    B, _, H, W = rgb.shape
    assert depth.shape == (B, 1, H, W), depth.shape
    assert H % stride == 0 and W % stride == 0, (H, W, stride)
    color = F.avg_pool2d(rgb, stride)  # [B, 3, h, w]
    valid_px = (depth > 0).to(depth.dtype)
    count = F.avg_pool2d(valid_px, stride)
    dsum = F.avg_pool2d(depth * valid_px, stride)
    d = torch.where(count > 0, dsum / count.clamp_min(1e-12), torch.zeros_like(dsum))
    h, w = H // stride, W // stride
    off = (stride - 1) / 2.0
    v, u = torch.meshgrid(
        torch.arange(h, device=rgb.device, dtype=rgb.dtype) * stride + off,
        torch.arange(w, device=rgb.device, dtype=rgb.dtype) * stride + off,
        indexing="ij",
    )
    return TokenBase(color.permute(0, 2, 3, 1), d[:, 0], count[:, 0] > 0, u, v, stride)


def backproject_tokens(u: torch.Tensor, v: torch.Tensor, z: torch.Tensor, K: torch.Tensor, T_world_camera: torch.Tensor) -> torch.Tensor:
    """World points of pixels (u, v) at z-depth z.

    u, v, z: [B, h, w] (u, v may broadcast from [h, w]); K [B, 3, 3]; T_world_camera [B, 4, 4].
    Returns [B, h, w, 3].
    """
    fx = K[:, 0, 0, None, None]
    fy = K[:, 1, 1, None, None]
    cx = K[:, 0, 2, None, None]
    cy = K[:, 1, 2, None, None]
    p = torch.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], dim=-1)  # [B, h, w, 3]
    R = T_world_camera[:, None, :3, :3]
    t = T_world_camera[:, None, None, :3, 3]
    return torch.einsum("bhij,bhwj->bhwi", R.expand(-1, p.shape[1], -1, -1), p) + t


def pad_to_multiple(rgb: torch.Tensor, depth: torch.Tensor, multiple: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad right/bottom so H and W are divisible by ``multiple`` (rgb with 0, depth with 0 = missing).

    rgb [B, 3, H, W]; depth [B, 1, H, W]. Returns padded [B, 3, H', W'], [B, 1, H', W'].
    """
    H, W = rgb.shape[2:]
    ph, pw = (-H) % multiple, (-W) % multiple
    if ph or pw:
        rgb = F.pad(rgb, (0, pw, 0, ph))
        depth = F.pad(depth, (0, pw, 0, ph))
    return rgb, depth


def frame_tensors(frame: Frame, T_world_camera: np.ndarray | torch.Tensor | None, device) -> tuple[torch.Tensor, ...]:
    """Batched tensors of one frame: rgb [1,3,H,W], depth [1,1,H,W], K [1,3,3], T_world_camera [1,4,4].

    The pose is ``T_world_camera`` if given, else the frame's, else the identity (camera frame).
    Raises DataError when the frame has no valid depth at all.
    """
    if not np.any(frame.depth > 0):
        raise DataError(f"frame {frame.index}: no valid depth anywhere (all {frame.width}x{frame.height} pixels are 0); cannot predict Gaussians")
    if T_world_camera is None:
        T_world_camera = frame.T_world_camera if frame.T_world_camera is not None else np.eye(4)
    T = torch.as_tensor(np.asarray(T_world_camera, dtype=np.float64) if not torch.is_tensor(T_world_camera) else T_world_camera)
    if tuple(T.shape) != (4, 4) or not torch.isfinite(T).all():
        raise DataError(f"frame {frame.index}: T_world_camera must be a finite [4, 4] matrix, got shape {list(T.shape)}")
    rgb = torch.from_numpy(np.ascontiguousarray(frame.rgb)).permute(2, 0, 1)[None].to(device)
    depth = torch.from_numpy(np.ascontiguousarray(frame.depth))[None, None].to(device)
    K = torch.from_numpy(frame.K.astype(np.float32))[None].to(device)
    return rgb, depth, K, T.to(device=device, dtype=torch.float32)[None]


class BaselinePredictor:
    """The non-learned baseline: one isotropic Gaussian per token (see the module docstring)."""

    def __init__(self, num_classes: int = 20, feature_dim: int = 64, radius_factor: float = 0.7, opacity: float = 0.9,
                 device="cpu", subdivide: int = 1) -> None:
        self.num_classes = int(num_classes)
        self.feature_dim = int(feature_dim)
        self.radius_factor = float(radius_factor)
        self.opacity = float(opacity)
        self.device = torch.device(device)
        #: Gaussians per token side (as the learned model's ``subdivide``): one Gaussian per
        #: cell of stride S / subdivide, i.e. as many Gaussians as a subdividing model makes.
        if subdivide not in SUBDIVISIONS:
            raise ValueError(f"BaselinePredictor: subdivide must be one of {SUBDIVISIONS}, got {subdivide!r}")
        self.subdivide = int(subdivide)

    def predict(self, frame: Frame, stage: int = 2, T_world_camera: np.ndarray | torch.Tensor | None = None) -> Gaussians:
        """Gaussians [N] of one frame in world coordinates (N = tokens / cells with valid depth)."""
        stride = stage_stride(stage) // self.subdivide
        rgb, depth, K, T = frame_tensors(frame, T_world_camera, self.device)
        rgb, depth = pad_to_multiple(rgb, depth, 32)
        base = token_base(rgb, depth, stride)
        means = backproject_tokens(base.u, base.v, base.depth, K, T)[base.valid]  # [N, 3]
        z = base.depth[base.valid]
        sigma = self.radius_factor * stride * z / K[0, 0, 0]
        n = means.shape[0]
        return Gaussians(
            means=means,
            log_scales=torch.log(sigma)[:, None].expand(n, 3).contiguous(),
            quats=torch.tensor([1.0, 0.0, 0.0, 0.0], device=self.device).expand(n, 4).contiguous(),
            opacity_logits=torch.full((n,), float(np.log(self.opacity / (1 - self.opacity))), device=self.device),
            colors=base.color[base.valid],
            sem_logits=torch.zeros(n, self.num_classes, device=self.device),
            features=torch.zeros(n, self.feature_dim, device=self.device),
            refine_count=torch.zeros(n, dtype=torch.int64, device=self.device),
            frame_id=torch.full((n,), int(frame.index), dtype=torch.int64, device=self.device),
        )
