"""Gaussian splat PLY files in the standard 3DGS layout, with semantic labels appended.

Layout (binary little-endian, one ``vertex`` element, float32 unless noted), exactly in
this order::

    x y z                      centre, world metres
    nx ny nz                   zeros (3DGS writes them)
    f_dc_0 f_dc_1 f_dc_2       colour as SH degree-0 coefficient: (rgb - 0.5) / C0
    f_rest_0 .. f_rest_44      zeros (degree-3 SH rest, channel-major as 3DGS writes)
    opacity                    logit of the opacity
    scale_0 scale_1 scale_2    log of the scales
    rot_0 rot_1 rot_2 rot_3    unit quaternion, wxyz
    label                      uchar class id = argmax of sem_logits (255 = none);
                               int32 when there are more than 255 classes
    label_conf                 softmax probability of that class (0 when no classes)

with C0 = 0.28209479177387814. Viewers that know 3DGS ignore the two trailing properties.
The header carries a comment ``gs4 num_classes C``.
"""

from __future__ import annotations

import os
import re

import numpy as np
import torch
from plyfile import PlyData, PlyElement

from gs4.data.classes import SCANNET20_CLASSES, SCANNET20_PALETTE, UNLABELLED, colorize_labels
from gs4.errors import DataError
from gs4.gaussians import Gaussians
from gs4.io._atomic import atomic_write

__all__ = ["SH_C0", "PLY_PROPERTIES", "write_ply", "read_ply", "gaussians_to_ply_array"]

SH_C0 = 0.28209479177387814
NUM_SH_REST = 45
PLY_PROPERTIES: tuple[str, ...] = (
    ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")
    + tuple(f"f_rest_{i}" for i in range(NUM_SH_REST))
    + ("opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3", "label", "label_conf")
)
_NUM_CLASSES_COMMENT = re.compile(r"^gs4 num_classes (\d+)$")
_REQUIRED = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")


def _labels_and_confidence(sem_logits: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """sem_logits [N, C] -> (labels [N] int64, confidence [N] float32)."""
    n, c = sem_logits.shape
    if c == 0:
        return np.full(n, UNLABELLED, dtype=np.int64), np.zeros(n, dtype=np.float32)
    prob = torch.softmax(sem_logits.detach().float(), dim=1)
    conf, lab = prob.max(dim=1)
    return lab.cpu().numpy().astype(np.int64), conf.cpu().numpy().astype(np.float32)


def gaussians_to_ply_array(
    gaussians: Gaussians, *, semantic: bool = False, class_palette: np.ndarray = SCANNET20_PALETTE
) -> np.ndarray:
    """The structured array of the PLY ``vertex`` element (fields in :data:`PLY_PROPERTIES` order). [N]"""
    g = gaussians.detach().to("cpu")
    n, c = len(g), g.num_classes
    label_type = "u1" if c <= UNLABELLED else "<i4"
    dtype = [(name, "<f4") for name in PLY_PROPERTIES[:-2]] + [("label", label_type), ("label_conf", "<f4")]
    out = np.zeros(n, dtype=dtype)
    means = g.means.float().numpy()
    out["x"], out["y"], out["z"] = means[:, 0], means[:, 1], means[:, 2]
    labels, conf = _labels_and_confidence(g.sem_logits)
    if semantic:
        palette = np.asarray(class_palette)
        if palette.ndim != 2 or palette.shape[1] != 3:
            raise DataError(f"write_ply: class_palette must be [C, 3] uint8 colours, got shape {list(palette.shape)}")
        rgb = colorize_labels(labels, palette.astype(np.uint8)).astype(np.float32) / 255.0
    else:
        rgb = g.colors.float().numpy()
    dc = (rgb - 0.5) / SH_C0
    for i in range(3):
        out[f"f_dc_{i}"] = dc[:, i]
    out["opacity"] = g.opacity_logits.float().numpy()
    log_scales = g.log_scales.float().numpy()
    for i in range(3):
        out[f"scale_{i}"] = log_scales[:, i]
    q = g.quats.double()
    q = (q / q.norm(dim=1, keepdim=True).clamp_min(1e-12)).float().numpy()
    for i in range(4):
        out[f"rot_{i}"] = q[:, i]
    out["label"] = labels
    out["label_conf"] = conf
    return out


def write_ply(
    path: str | os.PathLike,
    gaussians: Gaussians,
    *,
    semantic: bool = False,
    class_palette: np.ndarray = SCANNET20_PALETTE,
) -> None:
    """Write Gaussians as a 3DGS PLY (see the module docstring for the layout).

    semantic=True stores the class palette colour of each Gaussian's label instead of its
    colour (``map_semantic.ply``); unlabelled Gaussians (no classes) are black.
    The file is written to a temporary file in the same folder and renamed; on failure an
    existing file stays intact. A folder that is missing or not writable raises GS4Error.
    """
    arr = gaussians_to_ply_array(gaussians, semantic=semantic, class_palette=class_palette)
    comments = [f"gs4 num_classes {gaussians.num_classes}"]
    if semantic:
        comments.append("gs4 colours are the class palette")
    data = PlyData([PlyElement.describe(arr, "vertex")], text=False, byte_order="<", comments=comments)
    atomic_write(path, data.write, what="a PLY file")


def _num_classes_from_comments(comments: list[str]) -> int | None:
    for line in comments:
        m = _NUM_CLASSES_COMMENT.match(line.strip())
        if m:
            return int(m.group(1))
    return None


def _one_hot_logits(labels: np.ndarray, conf: np.ndarray, num_classes: int) -> np.ndarray:
    """Logits whose softmax puts ``conf`` on ``labels`` and the rest evenly elsewhere. [N, C] float32."""
    n, c = labels.shape[0], num_classes
    out = np.zeros((n, c), dtype=np.float64)
    if c <= 1:
        return out.astype(np.float32)
    valid = (labels >= 0) & (labels < c)
    p = np.clip(conf.astype(np.float64), 1.0 / c + 1e-6, 1.0)
    rest = np.log(np.maximum(1.0 - p, 1e-12) / (c - 1))  # [N]
    out[:] = rest[:, None]
    rows = np.nonzero(valid)[0]
    out[rows, labels[rows]] = np.log(p[rows])
    out[~valid] = 0.0
    return out.astype(np.float32)


def read_ply(path: str | os.PathLike, *, num_classes: int | None = None) -> Gaussians:
    """Read a 3DGS PLY (ours or another tool's) into Gaussians (float32, CPU).

    colors = clip(f_dc * C0 + 0.5, 0, 1) (higher SH bands are dropped); opacity_logits,
    log_scales and quats (wxyz) are read as stored. Semantics: when a ``label`` property is
    present, sem_logits [N, C] are "one-hot-ish" logits rebuilt from label and label_conf
    (softmax gives label_conf on the label and shares the rest evenly, so argmax and
    confidence survive the round trip; a label of 255 or >= C gives uniform logits). C is
    ``num_classes`` if given, else the ``gs4 num_classes`` header comment, else 20 (the
    ScanNet classes); without ``label`` sem_logits is [N, num_classes or 0] zeros.
    features is [N, 0], refine_count zeros, frame_id -1 (unknown): a PLY does not store
    them (use :func:`gs4.io.save_map` to resume a run).
    Raises DataError naming the file when it is missing, not a PLY or lacks properties.
    """
    try:
        ply = PlyData.read(str(path))
    except FileNotFoundError as exc:
        raise DataError(f"{path}: PLY file not found") from exc
    except Exception as exc:  # plyfile raises several types (PlyParseError, ValueError, struct.error)
        raise DataError(f"{path}: not a readable PLY file ({type(exc).__name__}: {exc})") from exc
    if "vertex" not in ply:
        raise DataError(f"{path}: PLY file has no 'vertex' element")
    v = ply["vertex"].data
    names = v.dtype.names or ()
    missing = [p for p in _REQUIRED if p not in names]
    if missing:
        raise DataError(f"{path}: PLY vertex element lacks the 3DGS properties {missing}")

    def col(*keys: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([np.asarray(v[k], dtype=np.float32) for k in keys], axis=1))

    n = len(v)
    means = col("x", "y", "z")
    colors = (col("f_dc_0", "f_dc_1", "f_dc_2") * SH_C0 + 0.5).clamp(0.0, 1.0)
    opacity_logits = col("opacity")[:, 0]
    log_scales = col("scale_0", "scale_1", "scale_2")
    quats = col("rot_0", "rot_1", "rot_2", "rot_3")
    c = num_classes if num_classes is not None else _num_classes_from_comments(list(ply.comments))
    if "label" in names:
        c = len(SCANNET20_CLASSES) if c is None else c
        labels = np.asarray(v["label"], dtype=np.int64)
        conf = np.asarray(v["label_conf"], dtype=np.float32) if "label_conf" in names else np.ones(n, dtype=np.float32)
        sem_logits = torch.from_numpy(_one_hot_logits(labels, conf, c))
    else:
        sem_logits = torch.zeros(n, c or 0)
    return Gaussians(
        means=means,
        log_scales=log_scales,
        quats=quats,
        opacity_logits=opacity_logits,
        colors=colors,
        sem_logits=sem_logits,
        features=torch.zeros(n, 0),
        refine_count=torch.zeros(n, dtype=torch.int64),
        frame_id=torch.full((n,), -1, dtype=torch.int64),
    )
