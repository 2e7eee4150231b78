"""Saved maps: every Gaussian field plus a JSON meta dict in one file, to resume a run.

The file is a ``torch.save`` of a plain dict (loadable with ``weights_only=True``)::

    {"format": "gs4-map", "version": 1,
     "tensors": {field name: CPU tensor, ...},   # all Gaussians fields
     "meta_json": "<json text>"}

``measured`` (bool) may be absent: files written before the field existed hold only measured Gaussians.

``meta`` must be JSON-serialisable with string keys (so the round trip is exact): store
the trajectory with :func:`encode_trajectory` and read it back with
:func:`decode_trajectory`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch

from gs4.errors import CheckpointError, GS4Error
from gs4.gaussians import BOOL_FIELDS, FLOAT_FIELDS, INT_FIELDS, Gaussians, GaussianMap
from gs4.io._atomic import atomic_write

__all__ = ["MAP_FORMAT", "MAP_VERSION", "save_map", "load_map", "encode_trajectory", "decode_trajectory"]

MAP_FORMAT = "gs4-map"
MAP_VERSION = 1


def _check_json(obj, where: str) -> None:
    """Raise GS4Error naming the first entry of ``obj`` that does not survive JSON exactly."""
    if obj is None or isinstance(obj, (bool, int, str)):
        return
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise GS4Error(f"save_map: meta{where} is {obj}; JSON holds only finite numbers")
        return
    if isinstance(obj, dict):
        for k, val in obj.items():
            if not isinstance(k, str):
                raise GS4Error(f"save_map: meta{where} has the key {k!r} of type {type(k).__name__}; JSON keys must be str")
            _check_json(val, f"{where}[{k!r}]")
        return
    if isinstance(obj, list):
        for i, val in enumerate(obj):
            _check_json(val, f"{where}[{i}]")
        return
    raise GS4Error(
        f"save_map: meta{where} is a {type(obj).__name__}; expected JSON types (dict with str keys, list, str, int, float, bool, None)"
    )


def save_map(path: str | os.PathLike, gaussians: Gaussians | GaussianMap, meta: dict) -> None:
    """Write all Gaussians fields (features, refine_count, frame_id included) and ``meta``.

    gaussians: Gaussians of N rows (or a GaussianMap: its live rows). meta: JSON-able dict
    (trajectory, config, frame index, class names, ...). Written atomically (temporary
    file + rename); a missing or unwritable folder or a non-JSON meta raises GS4Error.
    """
    g = gaussians.view() if isinstance(gaussians, GaussianMap) else gaussians
    if not isinstance(g, Gaussians):
        raise GS4Error(f"save_map: expected Gaussians or a GaussianMap, got {type(gaussians).__name__}")
    if not isinstance(meta, dict):
        raise GS4Error(f"save_map: meta must be a dict, got {type(meta).__name__}")
    _check_json(meta, "")
    payload = {
        "format": MAP_FORMAT,
        "version": MAP_VERSION,
        "tensors": {f.name: getattr(g, f.name).detach().to("cpu").contiguous() for f in fields(Gaussians)},
        "meta_json": json.dumps(meta),
    }
    atomic_write(path, lambda f: torch.save(payload, f), what="a map file")


def load_map(
    path: str | os.PathLike,
    *,
    device: str | torch.device = "cpu",
    num_classes: int | None = None,
    feature_dim: int | None = None,
) -> tuple[Gaussians, dict]:
    """Read a map written by :func:`save_map`. Returns (Gaussians on ``device``, meta).

    num_classes / feature_dim, when given, must match the saved map. A missing, corrupt or
    mismatching file raises CheckpointError naming the file.
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: map file not found")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (UnpicklingError, RuntimeError, EOFError, ...)
        raise CheckpointError(f"{p}: not a readable GS4 map file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != MAP_FORMAT:
        raise CheckpointError(f"{p}: not a GS4 map file (format tag {payload.get('format') if isinstance(payload, dict) else None!r}, expected {MAP_FORMAT!r})")
    if payload.get("version") != MAP_VERSION:
        raise CheckpointError(f"{p}: map file version {payload.get('version')!r}; this GS4 reads version {MAP_VERSION}")
    tensors = payload.get("tensors")
    if not isinstance(tensors, dict):
        raise CheckpointError(f"{p}: map file has no 'tensors' dict")
    wanted = FLOAT_FIELDS + INT_FIELDS
    missing = [k for k in wanted if not isinstance(tensors.get(k), torch.Tensor)]
    if missing:
        raise CheckpointError(f"{p}: map file lacks the Gaussian fields {missing}")
    for k in FLOAT_FIELDS:
        if not tensors[k].is_floating_point():
            raise CheckpointError(f"{p}: field {k} has dtype {tensors[k].dtype}; expected floating point")
    for k in INT_FIELDS:
        if tensors[k].dtype != torch.int64:
            raise CheckpointError(f"{p}: field {k} has dtype {tensors[k].dtype}; expected int64")
    # ``measured`` came after version 1's first files; a file without it has only measured Gaussians.
    for k in BOOL_FIELDS:
        if k in tensors and not (isinstance(tensors[k], torch.Tensor) and tensors[k].dtype == torch.bool):
            raise CheckpointError(f"{p}: field {k} is {getattr(tensors[k], 'dtype', type(tensors[k]).__name__)}; expected a bool tensor")
    try:
        g = Gaussians(**{k: tensors[k] for k in wanted}, **{k: tensors[k] for k in BOOL_FIELDS if k in tensors})
    except ValueError as exc:
        raise CheckpointError(f"{p}: inconsistent Gaussian fields: {exc}") from exc
    if num_classes is not None and g.num_classes != num_classes:
        raise CheckpointError(f"{p}: map has {g.num_classes} classes; expected {num_classes}")
    if feature_dim is not None and g.feature_dim != feature_dim:
        raise CheckpointError(f"{p}: map has feature dimension {g.feature_dim}; expected {feature_dim}")
    try:
        meta = json.loads(payload.get("meta_json", ""))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{p}: map file meta is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise CheckpointError(f"{p}: map file meta is a {type(meta).__name__}; expected a JSON object")
    return g.to(device), meta


def encode_trajectory(trajectory: dict[int, np.ndarray]) -> dict[str, list]:
    """Frame index -> [4, 4] T_world_camera as a JSON-able dict {"indices": [...], "T_world_camera": [[16 floats], ...]}."""
    idx = sorted(int(i) for i in trajectory)
    mats = []
    for i in idx:
        T = np.asarray(trajectory[i], dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise GS4Error(f"encode_trajectory: frame {i}: expected a finite [4, 4] T_world_camera, got shape {list(T.shape)}")
        mats.append([float(x) for x in T.reshape(-1)])
    return {"indices": idx, "T_world_camera": mats}


def decode_trajectory(obj: dict) -> dict[int, np.ndarray]:
    """Inverse of :func:`encode_trajectory`: frame index -> [4, 4] float64 T_world_camera."""
    try:
        idx = [int(i) for i in obj["indices"]]
        mats = np.asarray(obj["T_world_camera"], dtype=np.float64).reshape(len(idx), 4, 4)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"decode_trajectory: expected {{'indices': [M], 'T_world_camera': [M x 16]}}: {exc}") from exc
    return {i: mats[k] for k, i in enumerate(idx)}
