"""Argument checks shared by the metric functions."""

from __future__ import annotations

import numpy as np
import torch

from gs4.errors import MetricInputError

__all__ = ["MetricInputError", "as_tensor", "check_same_shape", "check_float", "check_last_dims"]


def as_tensor(x, name: str, *, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``x`` (tensor or array-like) as a tensor; non-tensors become float64 unless ``dtype`` is given."""
    if isinstance(x, torch.Tensor):
        return x if dtype is None else x.to(dtype)
    try:
        return torch.as_tensor(np.asarray(x), dtype=dtype if dtype is not None else torch.float64)
    except (TypeError, ValueError) as exc:
        raise MetricInputError(f"{name}: expected a tensor or array, got {type(x).__name__}: {exc}") from exc


def check_same_shape(a: torch.Tensor, b: torch.Tensor, name_a: str, name_b: str) -> None:
    if tuple(a.shape) != tuple(b.shape):
        raise MetricInputError(f"{name_a} has shape {list(a.shape)} but {name_b} has shape {list(b.shape)}; expected equal shapes")


def check_float(t: torch.Tensor, name: str) -> None:
    if not t.is_floating_point():
        raise MetricInputError(f"{name}: expected a floating-point tensor, got dtype {t.dtype}")


def check_last_dims(t: torch.Tensor, name: str, min_ndim: int, last: tuple[int | None, ...], spelled: str) -> None:
    """``t`` has at least ``min_ndim`` dims and its trailing dims match ``last`` (None = any)."""
    ok = t.ndim >= min_ndim and t.ndim >= len(last)
    if ok:
        tail = tuple(t.shape[t.ndim - len(last):])
        ok = all(e is None or e == s for e, s in zip(last, tail))
    if not ok:
        raise MetricInputError(f"{name}: expected shape {spelled}, got {list(t.shape)}")
