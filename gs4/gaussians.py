"""Semantic 3D Gaussians: a container of tensors, and the growing map that holds them.

Storage follows the activations named in each field: ``log_scales`` (exp gives the
scales), ``opacity_logits`` (sigmoid gives the opacities), ``quats`` (wxyz, unnormalised),
``colors`` in [0, 1], ``sem_logits`` (softmax gives class probabilities).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

FLOAT_FIELDS = ("means", "log_scales", "quats", "opacity_logits", "colors", "sem_logits", "features")
INT_FIELDS = ("refine_count", "frame_id")
BOOL_FIELDS = ("measured",)


@dataclass
class Gaussians:
    """N semantic Gaussians.

    means [N, 3] world metres; log_scales [N, 3]; quats [N, 4] wxyz; opacity_logits [N];
    colors [N, 3] in [0, 1]; sem_logits [N, C]; features [N, F]; refine_count [N] int64
    (times refined); frame_id [N] int64 (frame that created each Gaussian); measured [N]
    bool: the centre comes from a depth measurement (False for the stand-ins the predictor
    can put far along the ray of a cell without depth, ``PredictorConfig.missing_depth``:
    they render, but are not geometry). None = all measured.
    """

    means: torch.Tensor
    log_scales: torch.Tensor
    quats: torch.Tensor
    opacity_logits: torch.Tensor
    colors: torch.Tensor
    sem_logits: torch.Tensor
    features: torch.Tensor
    refine_count: torch.Tensor
    frame_id: torch.Tensor
    measured: torch.Tensor | None = None

    def __post_init__(self) -> None:
        n = self.means.shape[0]
        if self.measured is None:
            self.measured = torch.ones(n, dtype=torch.bool, device=self.means.device)
        if self.measured.dtype != torch.bool:
            raise ValueError(f"Gaussians.measured: expected dtype bool, got {self.measured.dtype}")
        expect = {
            "means": (n, 3),
            "log_scales": (n, 3),
            "quats": (n, 4),
            "opacity_logits": (n,),
            "colors": (n, 3),
            "refine_count": (n,),
            "frame_id": (n,),
            "measured": (n,),
        }
        for name, shape in expect.items():
            t = getattr(self, name)
            if tuple(t.shape) != shape:
                raise ValueError(f"Gaussians.{name}: expected shape {list(shape)}, got {list(t.shape)}")
        for name in ("sem_logits", "features"):
            t = getattr(self, name)
            if t.ndim != 2 or t.shape[0] != n:
                raise ValueError(f"Gaussians.{name}: expected shape [{n}, *], got {list(t.shape)}")

    # -- activations ------------------------------------------------------------------
    @property
    def scales(self) -> torch.Tensor:
        """[N, 3] linear scales."""
        return torch.exp(self.log_scales)

    @property
    def opacities(self) -> torch.Tensor:
        """[N] opacities in (0, 1)."""
        return torch.sigmoid(self.opacity_logits)

    @property
    def num_classes(self) -> int:
        return int(self.sem_logits.shape[1])

    @property
    def feature_dim(self) -> int:
        return int(self.features.shape[1])

    @property
    def device(self) -> torch.device:
        return self.means.device

    def __len__(self) -> int:
        return int(self.means.shape[0])

    # -- construction and selection ----------------------------------------------------
    @staticmethod
    def empty(num_classes: int, feature_dim: int, device=None, dtype=torch.float32) -> "Gaussians":
        f = lambda *s: torch.zeros(*s, device=device, dtype=dtype)  # noqa: E731
        i = lambda *s: torch.zeros(*s, device=device, dtype=torch.int64)  # noqa: E731
        return Gaussians(f(0, 3), f(0, 3), f(0, 4), f(0), f(0, 3), f(0, num_classes), f(0, feature_dim), i(0), i(0),
                         torch.zeros(0, device=device, dtype=torch.bool))

    def map_tensors(self, fn) -> "Gaussians":
        return Gaussians(**{f.name: fn(getattr(self, f.name)) for f in fields(self)})

    def select(self, index: torch.Tensor) -> "Gaussians":
        """Subset by a boolean mask [N] or an index tensor [M]."""
        return self.map_tensors(lambda t: t[index])

    def detach(self) -> "Gaussians":
        return self.map_tensors(lambda t: t.detach())

    def clone(self) -> "Gaussians":
        return self.map_tensors(lambda t: t.clone())

    def to(self, device) -> "Gaussians":
        return self.map_tensors(lambda t: t.to(device))

    @staticmethod
    def cat(parts: list["Gaussians"]) -> "Gaussians":
        assert parts, "Gaussians.cat needs at least one part"
        return Gaussians(**{f.name: torch.cat([getattr(p, f.name) for p in parts]) for f in fields(Gaussians)})


class GaussianMap:
    """The growing map: preallocated storage with amortised doubling.

    Appending copies only the new rows (the storage doubles when full), so growing the map
    by a frame's Gaussians does not copy the whole map. ``view()`` returns the live rows as
    views into the storage (no copy); ``gaussians()`` is an alias. Removing rows compacts
    in place.
    """

    def __init__(self, num_classes: int, feature_dim: int, device=None, capacity: int = 4096) -> None:
        self.num_classes = int(num_classes)
        self.feature_dim = int(feature_dim)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self._n = 0
        self._store = self._alloc(max(1, capacity))
        #: Incremented on every change; lets viewers and caches notice updates.
        self.version = 0

    def _alloc(self, capacity: int) -> Gaussians:
        g = Gaussians.empty(self.num_classes, self.feature_dim, device=self.device)
        return g.map_tensors(lambda t: t.new_zeros((capacity,) + tuple(t.shape[1:])))

    @property
    def capacity(self) -> int:
        return len(self._store)

    def __len__(self) -> int:
        return self._n

    def view(self) -> Gaussians:
        """The live Gaussians, as views into the storage. [N, ...]"""
        n = self._n
        return self._store.map_tensors(lambda t: t[:n])

    gaussians = view

    def append(self, new: Gaussians) -> torch.Tensor:
        """Append Gaussians; returns their indices in the map. [M] int64."""
        if new.num_classes != self.num_classes or new.feature_dim != self.feature_dim:
            raise ValueError(
                f"GaussianMap.append: map has C={self.num_classes}, F={self.feature_dim}; "
                f"new Gaussians have C={new.num_classes}, F={new.feature_dim}"
            )
        m = len(new)
        need = self._n + m
        if need > self.capacity:
            cap = self.capacity
            while cap < need:
                cap *= 2
            grown = self._alloc(cap)
            n = self._n
            for f in fields(Gaussians):
                getattr(grown, f.name)[:n] = getattr(self._store, f.name)[:n]
            self._store = grown
        start = self._n
        for f in fields(Gaussians):
            getattr(self._store, f.name)[start:need] = getattr(new, f.name).detach().to(self.device)
        self._n = need
        self.version += 1
        return torch.arange(start, need, device=self.device)

    def update(self, index: torch.Tensor, values: Gaussians) -> None:
        """Overwrite the rows ``index`` [M] with ``values`` (M Gaussians)."""
        assert index.ndim == 1 and len(values) == index.shape[0], (index.shape, len(values))
        for f in fields(Gaussians):
            dst = getattr(self._store, f.name)
            src = getattr(values, f.name).detach().to(self.device)
            if src.untyped_storage().data_ptr() == dst.untyped_storage().data_ptr():
                src = src.clone()  # a view of the storage itself (e.g. an unchanged field of view())
            dst[index] = src
        self.version += 1

    def keep(self, mask: torch.Tensor) -> None:
        """Keep only rows where mask [N] is True (compacting in place)."""
        assert mask.shape == (self._n,), (mask.shape, self._n)
        idx = torch.nonzero(mask, as_tuple=False)[:, 0]
        k = idx.shape[0]
        for f in fields(Gaussians):
            t = getattr(self._store, f.name)
            t[:k] = t[idx]
        self._n = int(k)
        self.version += 1

    def replace_all(self, g: Gaussians) -> None:
        """Replace the whole content (used when loading a saved map)."""
        self._n = 0
        self._store = self._alloc(max(len(g), 1024))
        if len(g):
            self.append(g)
        self.version += 1
