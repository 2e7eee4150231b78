"""Semantic metrics: confusion matrix, per-class IoU and mean IoU."""

from __future__ import annotations

import math

import torch

from gs4.data.classes import UNLABELLED
from gs4.metrics._checks import MetricInputError, as_tensor, check_same_shape

__all__ = ["confusion_matrix", "class_iou", "miou"]


def confusion_matrix(pred, gt, num_classes: int, ignore_index: int = UNLABELLED) -> torch.Tensor:
    """Counts of (ground truth, prediction) pairs.

    pred, gt: [...] integer class ids (tensors or arrays, same shape). Elements where
    gt == ignore_index are skipped; everywhere else gt must lie in [0, num_classes) and
    so must pred (a prediction of "nothing" is not a class: count such misses separately
    and pass them to :func:`miou` as ``missed``).
    Returns [C, C] int64 on pred's device: row = ground-truth class, column = predicted.
    """
    pred_t = as_tensor(pred, "confusion_matrix: pred", dtype=torch.int64)
    gt_t = as_tensor(gt, "confusion_matrix: gt", dtype=torch.int64).to(pred_t.device)
    check_same_shape(pred_t, gt_t, "confusion_matrix: pred", "gt")
    c = int(num_classes)
    if c <= 0:
        raise MetricInputError(f"confusion_matrix: num_classes must be positive, got {num_classes}")
    p = pred_t.reshape(-1).long()
    g = gt_t.reshape(-1).long()
    keep = g != ignore_index
    p, g = p[keep], g[keep]
    if g.numel():
        bad_g = (g < 0) | (g >= c)
        if bool(bad_g.any()):
            raise MetricInputError(
                f"confusion_matrix: gt holds id {int(g[bad_g][0])}; expected 0..{c - 1} or ignore_index={ignore_index}"
            )
        bad_p = (p < 0) | (p >= c)
        if bool(bad_p.any()):
            raise MetricInputError(
                f"confusion_matrix: pred holds id {int(p[bad_p][0])} where gt is labelled; expected 0..{c - 1}"
            )
    return torch.bincount(g * c + p, minlength=c * c).reshape(c, c)


def class_iou(confusion: torch.Tensor, missed: torch.Tensor | None = None) -> torch.Tensor:
    """Per-class intersection over union. confusion: [C, C] (rows gt); missed: [C] or None.

    ``missed[c]`` counts ground-truth elements of class c that received no prediction at
    all; they are false negatives of c. IoU_c = TP / (TP + FP + FN).
    Returns [C] float64; NaN for classes absent from both prediction and ground truth.
    """
    conf = as_tensor(confusion, "class_iou: confusion", dtype=torch.float64).to(torch.float64)
    if conf.ndim != 2 or conf.shape[0] != conf.shape[1]:
        raise MetricInputError(f"class_iou: confusion must be [C, C], got {list(conf.shape)}")
    tp = conf.diagonal()
    fn = conf.sum(dim=1) - tp
    fp = conf.sum(dim=0) - tp
    if missed is not None:
        m = as_tensor(missed, "class_iou: missed", dtype=torch.float64).to(conf)
        if tuple(m.shape) != (conf.shape[0],):
            raise MetricInputError(f"class_iou: missed must be [{conf.shape[0]}], got {list(m.shape)}")
        fn = fn + m
    union = tp + fp + fn
    return torch.where(union > 0, tp / union.clamp_min(1), torch.full_like(tp, math.nan))


def miou(confusion: torch.Tensor, missed: torch.Tensor | None = None) -> float:
    """Mean IoU over the classes present in the ground truth or the prediction.

    confusion: [C, C] counts (rows = ground truth, as :func:`confusion_matrix` returns);
    missed: [C] ground-truth elements per class that got no prediction, or None.
    Classes absent from both prediction and ground truth are excluded from the mean; a
    class that is only predicted counts with IoU 0. Returns NaN when no class is present.
    """
    iou = class_iou(confusion, missed)
    present = ~torch.isnan(iou)
    if not bool(present.any()):
        return math.nan
    return float(iou[present].mean())
