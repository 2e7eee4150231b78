"""Training samples of the predictor: an input frame and nearby supervision views drawn from cached scenes.

A sample is an input frame i of a scene and ``views - 1`` supervision frames j = i +/- k
(``min_offset <= k <= max_offset``), resized to the curriculum phase's resolution, mirrored,
rolled, zoomed and colour-jittered together, with each supervision view masked to the pixels
the input view also sees (:func:`gs4.train.losses.covisibility_mask`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from gs4.data.classes import UNLABELLED
from gs4.train.losses import ViewTargets, covisibility_mask
from gs4.train.predictor_config import PredictorDataConfig
from gs4.train.scenes import Scene


def scene_class_counts(scenes: list[Scene], num_classes: int) -> torch.Tensor:
    """[C] int64: labelled pixels with valid depth per class over every frame of the scenes
    (the counts behind ``loss.class_balance``)."""
    return torch.from_numpy(sum((sc.class_counts(num_classes) for sc in scenes), np.zeros(num_classes, np.int64)))


def turn_views(rgb: np.ndarray, depth: np.ndarray, labels: np.ndarray, K: np.ndarray, T: np.ndarray,
               roll_deg: float = 0.0, zoom: float = 1.0) -> tuple[np.ndarray, ...]:
    """Every view as its camera would have seen it rolled by ``roll_deg`` about its optical
    axis (the image turns counter-clockwise on screen for a positive angle) and with its focal
    lengths scaled by ``zoom`` (> 1: a narrower view, things larger in the image).

    rgb [V,H,W,3]; depth, labels [V,H,W]; K [3,3]; T [V,4,4] T_world_camera. Neither changes a
    point's depth, so the pixel map K' R K^-1 (K' = K with fx, fy scaled) is affine and exact
    for any fx, fy: colour is resampled bilinearly, depth and labels nearest. What no pixel of
    the original saw (the corners of a roll, the border of a zoom below 1) gets depth 0
    (missing) and no label; the poses become T R^T (same centres), the intrinsics K'.
    """
    a = np.deg2rad(roll_deg)
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # rolled camera coordinates from the original's
    K2 = K.copy()
    K2[0, 0] *= zoom
    K2[1, 1] *= zoom
    A = (K2 @ R @ np.linalg.inv(K))[:2]  # [2, 3] original pixel -> new pixel
    H, W = depth.shape[1:]
    warp = lambda im, interp, fill: cv2.warpAffine(im, A, (W, H), flags=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
    rgb = np.stack([warp(np.ascontiguousarray(x), cv2.INTER_LINEAR, (0.0, 0.0, 0.0)) for x in rgb])
    depth = np.stack([warp(np.ascontiguousarray(x), cv2.INTER_NEAREST, 0.0) for x in depth])
    lab = labels.astype(np.int32) if labels.dtype != np.uint8 else labels  # cv2 warps no int64
    lab = np.stack([warp(np.ascontiguousarray(x), cv2.INTER_NEAREST, UNLABELLED) for x in lab]).astype(labels.dtype)
    T = T.copy()
    T[:, :3, :3] = T[:, :3, :3] @ R.T
    return rgb, depth, lab, K2, T


def augment_views(rgb: np.ndarray, depth: np.ndarray, labels: np.ndarray, K: np.ndarray, T: np.ndarray,
                  rng: np.random.Generator, roll_deg: float = 0.0, zoom_max: float = 1.0) -> tuple[np.ndarray, ...]:
    """Mirror, roll, zoom and colour-jitter the views of one sample consistently.

    rgb [V,H,W,3]; depth, labels [V,H,W]; K [3,3]; T [V,4,4] T_world_camera. Mirroring flips
    every image left-right, sets cx' = W - 1 - cx and conjugates the poses with
    S = diag(-1, 1, 1, 1) (the mirrored scene seen by mirrored cameras: still rigid poses).
    With ``roll_deg`` > 0 every view is then rolled by one angle drawn uniformly from
    [-roll_deg, roll_deg], and with ``zoom_max`` > 1 zoomed by one factor drawn uniformly from
    [1, zoom_max] (:func:`turn_views`).
    """
    if rng.random() < 0.5:
        W = rgb.shape[2]
        rgb, depth, labels = rgb[:, :, ::-1], depth[:, :, ::-1], labels[:, :, ::-1]
        K = K.copy()
        K[0, 2] = W - 1 - K[0, 2]
        S = np.diag([-1.0, 1.0, 1.0, 1.0])
        T = S @ T @ S
    roll = rng.uniform(-roll_deg, roll_deg) if roll_deg > 0 else 0.0
    zoom = rng.uniform(1.0, zoom_max) if zoom_max > 1 else 1.0
    if roll or zoom != 1.0:
        rgb, depth, labels, K, T = turn_views(rgb, depth, labels, K, T, roll, zoom)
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


def _view_indices(n: int, cfg: PredictorDataConfig, rng: np.random.Generator) -> list[int]:
    """A random input frame of a scene of n frames, then its supervision frames."""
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
    return idx


def draw_batch(scenes: list[Scene], cfg: PredictorDataConfig, batch_size: int, width: int, height: int,
               rng: np.random.Generator) -> Batch:
    """Draw B random samples (input frame + views - 1 nearby supervision frames each) at width x height."""
    ins, views = [], []
    for _ in range(batch_size):
        scene = scenes[int(rng.integers(len(scenes)))]
        idx = _view_indices(len(scene), cfg, rng)
        rgb, depth, labels, K = scene.views(idx, width, height)
        T = scene.T_world_camera[idx]
        if cfg.augment:
            rgb, depth, labels, K, T = augment_views(rgb, depth, labels, K, T, rng, cfg.roll_deg, cfg.zoom_max)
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
