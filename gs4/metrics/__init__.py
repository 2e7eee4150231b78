"""Evaluation metrics, usable as losses where they are differentiable.

Image (torch, channels last): :func:`psnr`, :func:`ssim`, :func:`depth_l1`,
:func:`lpips_or_none`. Semantic: :func:`confusion_matrix`, :func:`class_iou`,
:func:`miou`. Trajectory: :func:`align_trajectory`, :func:`ate_rmse`,
:func:`relative_pose_error`, :func:`match_trajectories`. 3D against a ground-truth mesh:
:func:`sample_mesh_points`, :func:`observed_samples`, :func:`reconstruction_metrics`,
:func:`vote_labels`, :func:`miou_3d`.
"""

from gs4.metrics._checks import MetricInputError
from gs4.metrics.image import LPIPS_UNAVAILABLE, depth_l1, lpips_or_none, psnr, ssim
from gs4.metrics.reconstruction import miou_3d, observed_samples, reconstruction_metrics, sample_mesh_points, vote_labels
from gs4.metrics.semantic import class_iou, confusion_matrix, miou
from gs4.metrics.trajectory import Alignment, align_trajectory, ate_rmse, match_trajectories, relative_pose_error

__all__ = [
    "MetricInputError",
    "LPIPS_UNAVAILABLE",
    "psnr",
    "ssim",
    "depth_l1",
    "lpips_or_none",
    "confusion_matrix",
    "class_iou",
    "miou",
    "Alignment",
    "align_trajectory",
    "ate_rmse",
    "relative_pose_error",
    "match_trajectories",
    "sample_mesh_points",
    "observed_samples",
    "reconstruction_metrics",
    "vote_labels",
    "miou_3d",
]
