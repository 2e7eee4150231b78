"""Evaluation of a SLAM run the way the paper measures it.

Rendering metrics (PSNR, SSIM, LPIPS where its weights exist, depth L1, 2D mIoU) on every
``every``-th frame, rendered from the map at the estimated pose through the frame's
exposure (:meth:`SLAMSystem.exposure_of <gs4.slam.system.SLAMSystem.exposure_of>`: the
mapped frames' measured and optimised exposures, interpolated between them; the map's own
colours for a baseline map); ATE RMSE (cm) of the estimated trajectory against the
sequence's ground-truth / reference poses after rigid alignment; with ground-truth
geometry, reconstruction accuracy / completion / completion ratio / F-score at 7 cm of the
Gaussian centres (opacity >= 0.5) and 3D mIoU, against the ground-truth surface the
evaluated frames observed (``reconstruction``, ``miou_3d``; see
:func:`gs4.metrics.observed_samples`) and against the whole mesh (``*_full_mesh``).
"""

from __future__ import annotations

import numpy as np
import torch

from gs4.data.base import Sequence
from gs4.data.frame import Frame
from gs4.metrics import ate_rmse, confusion_matrix, depth_l1, lpips_or_none, match_trajectories, miou, miou_3d, psnr, reconstruction_metrics, ssim

#: metrics.json's explanation of the two kinds of 3D figures.
RECONSTRUCTION_NOTE = (
    "reconstruction and miou_3d: against the ground-truth surface observed by the evaluated frames "
    "(in their view, on a pixel whose depth agrees within 5 cm + 3 %); *_full_mesh: against the whole mesh"
)

__all__ = ["evaluate_frame", "evaluate_run", "trajectory_error_cm"]


def _frame_metrics(system, frame: Frame, T_world_camera: np.ndarray, semantics: bool) -> tuple[dict, torch.Tensor | None, tuple]:
    view = system.render_view(T_world_camera, frame.K, frame.width, frame.height, exposure=system.exposure_of(frame.index))
    pred = torch.from_numpy(view.rgb)[None]
    gt = torch.from_numpy(frame.rgb)[None]
    out = {
        "psnr": float(psnr(pred, gt)[0]),
        "ssim": float(ssim(pred, gt)[0]),
        "depth_l1_cm": 100.0 * float(depth_l1(torch.from_numpy(view.depth)[None], torch.from_numpy(frame.depth)[None])[0]),
    }
    conf = None
    if semantics and frame.labels is not None and system.map.num_classes:
        conf = semantic_confusion(view.semantic, frame.labels, system.map.num_classes)
        out["miou_2d"] = 100.0 * miou(conf[:, :-1], conf[:, -1])
    return out, conf, (pred, gt)


def semantic_confusion(pred: np.ndarray, gt: np.ndarray, num_classes: int) -> torch.Tensor:
    """Confusion counts [C, C + 1]: rows ground truth, columns prediction, last column the
    labelled pixels the map did not cover (rendered as UNLABELLED), which count as misses.

    pred, gt: [H, W] int64 class ids (UNLABELLED = 255).
    """
    from gs4.data.classes import UNLABELLED

    pred_t, gt_t = torch.from_numpy(pred), torch.from_numpy(gt)
    covered = pred_t != UNLABELLED
    conf = confusion_matrix(torch.where(covered, pred_t, 0), torch.where(covered, gt_t, UNLABELLED), num_classes)
    labelled = (gt_t != UNLABELLED) & (gt_t >= 0) & (gt_t < num_classes)
    missed = torch.bincount(gt_t[labelled & ~covered], minlength=num_classes)[:num_classes]
    return torch.cat([conf, missed[:, None]], dim=1)


def evaluate_frame(system, frame: Frame, T_world_camera: np.ndarray, *, semantics: bool = True) -> dict:
    """PSNR, SSIM, depth L1 (cm) and, with labels, 2D mIoU (%) of the map rendered at one frame."""
    return _frame_metrics(system, frame, T_world_camera, semantics)[0]


def trajectory_error_cm(estimated: dict[int, np.ndarray], reference: dict[int, np.ndarray]) -> float | None:
    """ATE RMSE in cm after rigid alignment, over the frames both trajectories know (None if < 3)."""
    idx, est, ref = match_trajectories(estimated, reference)
    if len(idx) < 3:
        return None
    return 100.0 * ate_rmse(est, ref)


def evaluate_run(system, sequence: Sequence, frame_indices: list[int], reference: dict[int, np.ndarray], *, every: int = 5,
                 semantics: bool = True, reconstruction: bool = True, threshold_m: float = 0.07, samples: int = 200_000) -> dict:
    """The final metrics of a run over the processed ``frame_indices`` (the paper's protocol).

    reference: ground-truth / reference T_world_camera [4, 4] by frame index (may be empty).
    """
    traj = system.trajectory()
    evaluated = [i for i in frame_indices if i % every == 0 and i in traj]
    per_frame = []
    conf_total = None
    lpips_vals: list[float] = []
    lpips_note = ""
    geometry = sequence.geometry() if reconstruction else None
    # (K, ground-truth T_world_camera, depth) of the evaluated frames: what the sequence observed.
    # Kept only when there is a mesh to cull (a long run would otherwise hold every evaluated depth map).
    views = []
    for i in evaluated:
        frame = sequence[i]
        if geometry is not None and frame.T_world_camera is not None:
            views.append((frame.K, frame.T_world_camera, frame.depth))
        m, conf, (pred, gt) = _frame_metrics(system, frame, traj[i], semantics)
        value, lpips_note = lpips_or_none(pred, gt)
        if value is not None:
            lpips_vals.append(value)
        m["frame"] = i
        per_frame.append(m)
        if conf is not None:
            conf_total = conf if conf_total is None else conf_total + conf
    mean = lambda key: float(np.mean([m[key] for m in per_frame])) if per_frame else None  # noqa: E731
    result: dict = {
        "evaluated_frames": [m["frame"] for m in per_frame],
        "psnr": mean("psnr"),
        "ssim": mean("ssim"),
        "lpips": float(np.mean(lpips_vals)) if lpips_vals else None,
        "depth_l1_cm": mean("depth_l1_cm"),
        "miou_2d": 100.0 * miou(conf_total[:, :-1], conf_total[:, -1]) if conf_total is not None else None,
        "per_frame": per_frame,
    }
    if result["lpips"] is None:
        result["lpips_note"] = lpips_note
    result["ate_rmse_cm"] = trajectory_error_cm(traj, reference) if reference else None
    for key in ("miou_3d", "reconstruction", "miou_3d_full_mesh", "reconstruction_full_mesh"):
        result[key] = None
    if geometry is not None and len(system.map):
        snap = system.snapshot()
        # The geometry: opaque Gaussians placed from depth (not the far stand-ins for cells without it).
        keep = snap.opacities >= 0.5
        if snap.measured is not None:
            keep &= snap.measured
        pts = snap.means[keep]
        if len(pts):
            # the ground truth the evaluated frames observed (without ground-truth poses: the whole mesh), and the whole mesh
            for suffix, v in (("", views or None), ("_full_mesh", None)):
                result["reconstruction" + suffix] = reconstruction_metrics(pts, geometry, threshold_m, num_samples=samples, views=v)
                if semantics and system.map.num_classes:
                    result["miou_3d" + suffix] = 100.0 * miou_3d(pts, snap.labels[keep], geometry, num_classes=system.map.num_classes,
                                                                 num_samples=samples, views=v)
    return result
