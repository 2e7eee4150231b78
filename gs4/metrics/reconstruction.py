"""3D metrics against a ground-truth mesh: accuracy, completion, F-score and 3D mIoU.

The mesh is :class:`gs4.data.SceneGeometry` (vertices, triangles, per-face class ids). It
is turned into points by sampling its surface uniformly by area with a fixed seed, so the
same scene always gives the same figures. Distances are Euclidean, in metres, found with
``scipy.spatial.cKDTree``.

A sequence usually sees only part of its scene. With ``views`` (the frames' intrinsics,
ground-truth poses and depth) the ground-truth samples are culled to the surface those
frames observed (:func:`observed_samples`), as SLAM evaluations cull the ground-truth mesh
to the camera frusta (NICE-SLAM, Co-SLAM): completion, completion ratio, F-score and 3D
mIoU then measure what the sequence could have mapped, not the rooms it never saw.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import cKDTree

from gs4.camera import project_points
from gs4.data.classes import UNLABELLED
from gs4.data.frame import SceneGeometry
from gs4.metrics._checks import MetricInputError
from gs4.metrics.semantic import confusion_matrix, miou

__all__ = ["sample_mesh_points", "observed_samples", "reconstruction_metrics", "miou_3d", "vote_labels"]

DEFAULT_SAMPLES = 200_000


def _as_numpy(x, *, dtype) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _points(points, name: str) -> np.ndarray:
    p = _as_numpy(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MetricInputError(f"{name}: expected points of shape [P, 3], got {list(p.shape)}")
    if not np.isfinite(p).all():
        raise MetricInputError(f"{name}: points hold non-finite values")
    return p


def sample_mesh_points(geometry: SceneGeometry, num_samples: int = DEFAULT_SAMPLES, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points drawn uniformly over the mesh surface (area-weighted faces, uniform barycentrics).

    Returns (points [S, 3] float64, face_index [S] int64). Deterministic for a seed.
    Degenerate (zero-area) faces are never drawn.
    """
    if num_samples < 1:
        raise MetricInputError(f"sample_mesh_points: num_samples must be >= 1, got {num_samples}")
    v = np.asarray(geometry.vertices, dtype=np.float64)
    tri = np.asarray(geometry.triangles, dtype=np.int64)
    if tri.shape[0] == 0:
        raise MetricInputError("sample_mesh_points: the ground-truth mesh has no triangles")
    if tri.min() < 0 or tri.max() >= v.shape[0]:
        raise MetricInputError(f"sample_mesh_points: triangle indices span {tri.min()}..{tri.max()} but there are {v.shape[0]} vertices")
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)  # [T]
    total = area.sum()
    if not total > 0:
        raise MetricInputError("sample_mesh_points: the ground-truth mesh has zero surface area")
    rng = np.random.default_rng(seed)
    face = rng.choice(tri.shape[0], size=num_samples, p=area / total)
    r1 = rng.random(num_samples)
    r2 = rng.random(num_samples)
    s = np.sqrt(r1)
    w_a = 1.0 - s
    w_b = s * (1.0 - r2)
    w_c = s * r2
    pts = w_a[:, None] * a[face] + w_b[:, None] * b[face] + w_c[:, None] * c[face]
    return pts, face.astype(np.int64)


def observed_samples(points, views, *, depth_tolerance: float = 0.05, relative_tolerance: float = 0.03,
                     near: float = 0.01) -> np.ndarray:
    """Which surface points some view observed. Returns [S] bool.

    points: [S, 3] world metres (samples of the ground-truth surface); views: a sequence of
    (K [3, 3] OpenCV intrinsics, T_world_camera [4, 4], depth [H, W] metres, 0 = missing).
    A point is observed by a view when it lies in front of the camera (z > ``near``) and
    projects into the image onto a pixel with valid depth within ``depth_tolerance`` +
    ``relative_tolerance`` * depth of its own camera depth: the sensor saw that surface
    there, so points outside the frustum, behind other surfaces or on depth holes are not
    observed.
    """
    p = _points(points, "observed_samples: points")
    seen = np.zeros(p.shape[0], dtype=bool)
    for n, view in enumerate(views):
        K, T, depth = (np.asarray(a, dtype=np.float64) for a in view)
        if K.shape != (3, 3) or T.shape != (4, 4) or depth.ndim != 2:
            raise MetricInputError(
                f"observed_samples: view {n} must be (K [3, 3], T_world_camera [4, 4], depth [H, W]); "
                f"got {list(K.shape)}, {list(T.shape)}, {list(depth.shape)}"
            )
        if not (np.isfinite(K).all() and np.isfinite(T).all()):
            raise MetricInputError(f"observed_samples: view {n} has non-finite intrinsics or pose")
        uv, z = (t.numpy() for t in project_points(torch.from_numpy(p), torch.from_numpy(K), torch.from_numpy(T)))
        front = z > near
        u, v = (np.floor(np.where(front, c, -1.0) + 0.5).astype(np.int64) for c in (uv[:, 0], uv[:, 1]))  # nearest pixel
        h, w = depth.shape
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.zeros(p.shape[0])
        d[inside] = depth[v[inside], u[inside]]
        d = np.where(np.isfinite(d), d, 0.0)
        seen |= inside & (d > 0) & (np.abs(z - d) <= depth_tolerance + relative_tolerance * d)
    return seen


def reconstruction_metrics(
    points,
    geometry: SceneGeometry,
    threshold: float = 0.07,
    *,
    num_samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    views=None,
) -> dict[str, float]:
    """Accuracy, completion, completion ratio and F-score of reconstructed points.

    points: [P, 3] reconstruction (e.g. Gaussian centres) in world metres.
    geometry: the ground-truth mesh; ``num_samples`` points are sampled on it (seeded).
    Returns a dict (distances in metres, ratios in [0, 1]):

    - accuracy: mean distance from each reconstruction point to its nearest GT sample;
    - completion: mean distance from each GT sample to its nearest reconstruction point;
    - completion_ratio: fraction of GT samples within ``threshold`` of the reconstruction
      (this is the recall);
    - precision: fraction of reconstruction points within ``threshold`` of a GT sample;
    - fscore: 2 * precision * recall / (precision + recall) (0 when both are 0).

    With ``views`` (see :func:`observed_samples`) completion and completion ratio (so the
    F-score) count only the GT samples those views observed; accuracy and precision still
    measure against all samples (a point on unobserved ground truth is not an error), and
    ``observed_fraction`` is the share of samples kept.
    An empty reconstruction gives accuracy NaN, completion +inf and ratios 0.
    """
    p = _points(points, "reconstruction_metrics: points")
    if not threshold > 0:
        raise MetricInputError(f"reconstruction_metrics: threshold must be positive, got {threshold}")
    gt, _ = sample_mesh_points(geometry, num_samples, seed=seed)
    extra = {}
    target = gt
    if views is not None:
        seen = observed_samples(gt, views)
        extra["observed_fraction"] = float(seen.mean())
        target = gt[seen]
    if p.shape[0] == 0 or target.shape[0] == 0:
        return {"accuracy": math.nan, "completion": math.inf, "completion_ratio": 0.0, "precision": 0.0, "fscore": 0.0, **extra}
    d_acc, _ = cKDTree(gt).query(p, k=1)  # [P]
    d_comp, _ = cKDTree(p).query(target, k=1)  # [S] (observed)
    precision = float((d_acc < threshold).mean())
    recall = float((d_comp < threshold).mean())
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {
        "accuracy": float(d_acc.mean()),
        "completion": float(d_comp.mean()),
        "completion_ratio": recall,
        "precision": precision,
        "fscore": fscore,
        **extra,
    }


def vote_labels(query, points, labels, *, k: int = 5, radius: float = 0.07, num_classes: int | None = None) -> np.ndarray:
    """Class of each query point by majority vote of its k nearest labelled points within radius.

    query: [S, 3]; points: [P, 3]; labels: [P] class ids (UNLABELLED = 255 do not vote).
    Ties go to the class of the nearest voter among the tied classes. A query with no
    voter within ``radius`` gets UNLABELLED. Returns [S] int64.
    """
    q = _points(query, "vote_labels: query")
    p = _points(points, "vote_labels: points")
    lab = _as_numpy(labels, dtype=np.int64)
    if lab.shape != (p.shape[0],):
        raise MetricInputError(f"vote_labels: labels must be [{p.shape[0]}] (one per point), got {list(lab.shape)}")
    if k < 1 or not radius > 0:
        raise MetricInputError(f"vote_labels: need k >= 1 and radius > 0, got k={k}, radius={radius}")
    keep = (lab >= 0) & (lab != UNLABELLED)
    if num_classes is not None:
        keep &= lab < num_classes
    p, lab = p[keep], lab[keep]
    out = np.full(q.shape[0], UNLABELLED, dtype=np.int64)
    if p.shape[0] == 0 or q.shape[0] == 0:
        return out
    kk = min(k, p.shape[0])
    dist, idx = cKDTree(p).query(q, k=kk, distance_upper_bound=radius)
    dist = dist.reshape(q.shape[0], kk)
    idx = idx.reshape(q.shape[0], kk)
    found = np.isfinite(dist)  # [S, k]; missing neighbours have idx == len(p)
    c = int(lab.max()) + 1
    s = q.shape[0]
    votes = np.zeros((s, c), dtype=np.float64)
    rows = np.broadcast_to(np.arange(s)[:, None], idx.shape)
    neigh = lab[np.where(found, idx, 0)]
    np.add.at(votes, (rows[found], neigh[found]), 1.0)
    has = found[:, 0]
    # Counts are integers: half a vote for the nearest neighbour only breaks ties.
    votes[np.arange(s)[has], neigh[has, 0]] += 0.5
    out[has] = votes[has].argmax(axis=1)
    return out


def miou_3d(
    points,
    labels,
    geometry: SceneGeometry,
    *,
    k: int = 5,
    radius: float = 0.07,
    num_classes: int | None = None,
    num_samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    views=None,
) -> float:
    """3D mean IoU: the reconstruction labelled by 3D neighbourhood voting against the GT mesh.

    points: [P, 3] reconstruction positions (e.g. Gaussian centres); labels: [P] their
    class ids (e.g. argmax of sem_logits).
    Procedure: sample ``num_samples`` points uniformly by area on the ground-truth mesh
    (seeded), each carrying its face's class id; give each sample the majority class of the
    k nearest reconstruction points within ``radius`` (:func:`vote_labels`); compare with
    the face labels in a confusion matrix and take the mean IoU over classes present in
    ground truth or prediction. Samples on unlabelled faces (255) are skipped; samples with
    no reconstruction point within ``radius`` count as misses (false negatives of their
    class), so an incomplete map is penalised. With ``views`` only the samples those views
    observed count (:func:`observed_samples`). ``num_classes`` defaults to one more than
    the largest class id seen in either labelling.
    """
    p = _points(points, "miou_3d: points")
    lab = _as_numpy(labels, dtype=np.int64)
    if lab.shape != (p.shape[0],):
        raise MetricInputError(f"miou_3d: labels must be [{p.shape[0]}] (one per point), got {list(lab.shape)}")
    gt_pts, face = sample_mesh_points(geometry, num_samples, seed=seed)
    gt_lab = np.asarray(geometry.face_labels, dtype=np.int64)[face]
    if views is not None:
        observed = observed_samples(gt_pts, views)
        gt_pts, gt_lab = gt_pts[observed], gt_lab[observed]
    if num_classes is None:
        seen = np.concatenate([gt_lab[gt_lab != UNLABELLED], lab[lab != UNLABELLED]])
        num_classes = int(seen.max()) + 1 if seen.size else 1
    bad = (gt_lab != UNLABELLED) & ((gt_lab < 0) | (gt_lab >= num_classes))
    if bad.any():
        raise MetricInputError(f"miou_3d: ground-truth face label {int(gt_lab[bad][0])} is outside 0..{num_classes - 1}")
    pred = vote_labels(gt_pts, p, lab, k=k, radius=radius, num_classes=num_classes)
    labelled = gt_lab != UNLABELLED
    voted = labelled & (pred != UNLABELLED)
    conf = confusion_matrix(pred[voted], gt_lab[voted], num_classes)
    missed = np.bincount(gt_lab[labelled & ~voted], minlength=num_classes)
    return miou(conf, torch.as_tensor(missed))
