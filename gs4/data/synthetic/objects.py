"""Furniture assembled from parts (legs, seats, backs, frames, cushions, handles).

Every builder draws one object in its local frame: the footprint is centred on the
origin, x spans the width w, y the depth d with the front at +y (the side that faces into
the room; the back at -y goes against a wall), z the height from the floor (or from the
object's mounting height). ``Placer`` maps the local frame to the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gs4.data.classes import UNLABELLED
from gs4.data.synthetic.mesh import MeshBuilder, rot_x, rot_z

WALL, FLOOR, CABINET, BED, CHAIR, SOFA, TABLE, DOOR, WINDOW, BOOKSHELF = range(10)
PICTURE, COUNTER, DESK, CURTAIN, FRIDGE, SHOWER_CURTAIN, TOILET, SINK, BATHTUB, OTHER = range(10, 20)
PROP = UNLABELLED  # surfaces outside the 20 classes (ceiling, lamps, screens, mirrors, plants)

UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Palette:
    """Material ids of one scene, grouped by what they look like (lists to choose from)."""

    wood: list[int]
    light_wood: list[int]
    fabric: list[int]
    leather: list[int]
    paint: list[int]
    white: int
    metal: list[int]
    black: int
    ceramic: int
    books: list[int]
    screen: int
    mirror: int
    outside: int
    pictures: list[int]
    mattress: int
    lamp: int
    plant: int
    cardboard: int
    carpet: list[int]
    steel: int


def jitter(rng: np.random.Generator, amount: float = 0.08) -> np.ndarray:
    """A per-object colour multiplier around 1 (per-channel variation)."""
    return np.clip(1.0 + amount * rng.standard_normal(3) + amount * rng.standard_normal(), 0.5, 1.5)


def pick(rng: np.random.Generator, options: list[int]) -> int:
    return int(options[int(rng.integers(len(options)))])


class Placer:
    """Draws parts given in an object's local frame at (x, y, z0) with yaw about +z."""

    def __init__(self, mb: MeshBuilder, x: float, y: float, yaw: float, z0: float = 0.0) -> None:
        self.mb = mb
        self.R = rot_z(yaw)
        self.t = np.array([x, y, z0])
        mb.new_object()

    def p(self, local) -> np.ndarray:
        return self.t + self.R @ np.asarray(local, dtype=np.float64)

    def v(self, local) -> np.ndarray:
        return self.R @ np.asarray(local, dtype=np.float64)

    def box(self, lo, hi, cls, mat, tint=(1, 1, 1), R_local=None) -> None:
        """Axis-aligned (in the local frame) box from corner lo [3] to corner hi [3]."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        c = (lo + hi) / 2
        half = np.abs(hi - lo) / 2
        R = self.R if R_local is None else self.R @ R_local
        self.mb.box(self.p(c), half, cls, mat, tint, R)

    def cyl(self, base, r, h, cls, mat, tint=(1, 1, 1), axis=(0, 0, 1), **kw) -> None:
        self.mb.cylinder(self.p(base), self.v(axis), r, h, cls, mat, tint, **kw)

    def ellipsoid(self, c, radii, cls, mat, tint=(1, 1, 1), R_local=None, **kw) -> None:
        R = self.R if R_local is None else self.R @ R_local
        self.mb.ellipsoid(self.p(c), radii, cls, mat, tint, R, **kw)

    def quad(self, p0, eu, ev, cls, mat, tint=(1, 1, 1), stretch=False) -> None:
        self.mb.quad(self.p(p0), self.v(eu), self.v(ev), cls, mat, tint, stretch=stretch)

    def sheet(self, p0, eu, ev, amp, folds, cls, mat, tint=(1, 1, 1), **kw) -> None:
        self.mb.sheet(self.p(p0), self.v(eu), self.v(ev), amp, folds, cls, mat, tint, **kw)


def _legs(pl: Placer, w, d, h, inset, r, cls, mat, tint, round_legs: bool) -> None:
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (w / 2 - inset), sy * (d / 2 - inset)
            if round_legs:
                pl.cyl((x, y, 0), r, h, cls, mat, tint, segments=8)
            else:
                pl.box((x - r, y - r, 0), (x + r, y + r, h), cls, mat, tint)


def fronts(pl: Placer, cls, x0, x1, z0, z1, y, rows, cols, mat, tint, handle_mat, rng, drawers: bool) -> None:
    """A grid of door / drawer fronts on the plane y (front), with handles."""
    gap = 0.004
    xs = np.linspace(x0, x1, cols + 1)
    zs = np.linspace(z0, z1, rows + 1)
    for i in range(cols):
        for j in range(rows):
            a, b = xs[i] + gap, xs[i + 1] - gap
            c, e = zs[j] + gap, zs[j + 1] - gap
            pl.box((a, y, c), (b, y + 0.018, e), cls, mat, tint)
            hy = y + 0.018
            if drawers or rows > cols:
                hx, hz = (a + b) / 2, e - min(0.06, (e - c) / 3)
                pl.box((hx - min(0.07, (b - a) / 4), hy, hz - 0.007), (hx + min(0.07, (b - a) / 4), hy + 0.025, hz + 0.007), cls, handle_mat)
            else:
                hx = b - 0.04 if i % 2 == 0 else a + 0.04
                hz = (c + e) / 2 if e - c < 1.0 else c + 0.95 - z0
                hl = min(0.12, (e - c) / 3)
                pl.box((hx - 0.007, hy, hz - hl / 2), (hx + 0.007, hy + 0.025, hz + hl / 2), cls, handle_mat)


# -- seating -----------------------------------------------------------------------
def chair(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    style = rng.choice(["wood", "upholstered", "office", "metal"], p=[0.35, 0.25, 0.25, 0.15])
    sh = rng.uniform(0.42, 0.48)
    tint = jitter(rng)
    if style == "office":
        base = pick(rng, [pal.black, *pal.metal])
        for k in range(5):
            a = 2 * np.pi * k / 5 + rng.uniform(0, 0.3)
            R = rot_z(a)
            pl.box((-0.015, 0, 0.04), (0.015, 0.3, 0.08), CHAIR, base, R_local=R)
            tip = R @ np.array([0.0, 0.3, 0.0])
            pl.cyl((tip[0], tip[1], 0.0), 0.025, 0.04, CHAIR, pal.black, segments=6)
        pl.cyl((0, 0, 0.08), 0.025, sh - 0.14, CHAIR, base, segments=8)
        fab = pick(rng, pal.fabric + pal.leather)
        pl.box((-w / 2, -d / 2 + 0.05, sh - 0.07), (w / 2, d / 2, sh), CHAIR, fab, tint)
        pl.box((-w / 2 + 0.03, -d / 2, sh + 0.08), (w / 2 - 0.03, -d / 2 + 0.07, h), CHAIR, fab, tint, R_local=rot_x(-0.12))
        pl.box((-0.03, -d / 2 + 0.03, sh - 0.05), (0.03, -d / 2 + 0.07, sh + 0.12), CHAIR, base)
        if rng.random() < 0.5:
            for sx in (-1, 1):
                x = sx * (w / 2 - 0.02)
                pl.box((x - 0.02, -0.05, sh + 0.18), (x + 0.02, d / 2 - 0.08, sh + 0.21), CHAIR, pal.black)
                pl.box((x - 0.012, 0.0, sh), (x + 0.012, 0.03, sh + 0.18), CHAIR, pal.black)
        return
    frame = pick(rng, pal.metal) if style == "metal" else pick(rng, pal.wood + pal.light_wood)
    _legs(pl, w, d, sh - 0.04, 0.035, 0.018, CHAIR, frame, tint, round_legs=style == "metal")
    seat_mat = pick(rng, pal.fabric) if style == "upholstered" else frame
    pl.box((-w / 2, -d / 2, sh - 0.04), (w / 2, d / 2, sh), CHAIR, frame, tint)
    if style == "upholstered":
        pl.box((-w / 2 + 0.01, -d / 2 + 0.01, sh), (w / 2 - 0.01, d / 2 - 0.01, sh + 0.05), CHAIR, seat_mat, jitter(rng))
    for sx in (-1, 1):
        x = sx * (w / 2 - 0.035)
        pl.box((x - 0.018, -d / 2 + 0.017, sh), (x + 0.018, -d / 2 + 0.053, h), CHAIR, frame, tint)
    if rng.random() < 0.5:
        pl.box((-w / 2 + 0.03, -d / 2 + 0.02, h - 0.22), (w / 2 - 0.03, -d / 2 + 0.045, h - 0.02), CHAIR, seat_mat, tint)
    else:
        n = int(rng.integers(2, 5))
        for k in range(n):
            z = sh + 0.1 + (h - sh - 0.15) * (k + 1) / (n + 0.5)
            pl.box((-w / 2 + 0.03, -d / 2 + 0.02, z - 0.025), (w / 2 - 0.03, -d / 2 + 0.045, z + 0.025), CHAIR, frame, tint)


def armchair(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    fab = pick(rng, pal.fabric + pal.leather)
    tint = jitter(rng)
    _legs(pl, w, d, 0.1, 0.06, 0.02, CHAIR, pick(rng, pal.wood), tint, round_legs=True)
    pl.box((-w / 2, -d / 2, 0.1), (w / 2, d / 2, 0.38), CHAIR, fab, tint)
    pl.box((-w / 2 + 0.14, -d / 2 + 0.18, 0.38), (w / 2 - 0.14, d / 2 - 0.02, 0.48), CHAIR, fab, tint * 1.05)
    pl.box((-w / 2, -d / 2, 0.38), (w / 2, -d / 2 + 0.18, h), CHAIR, fab, tint)
    for sx in (-1, 1):
        x0, x1 = (w / 2 - 0.14, w / 2) if sx > 0 else (-w / 2, -w / 2 + 0.14)
        pl.box((x0, -d / 2 + 0.18, 0.38), (x1, d / 2, 0.62), CHAIR, fab, tint)


def sofa(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    fab = pick(rng, pal.fabric + pal.leather)
    tint = jitter(rng, 0.1)
    arm = rng.uniform(0.12, 0.22)
    seat_z = rng.uniform(0.4, 0.46)
    _legs(pl, w, d, 0.09, 0.07, 0.02, SOFA, pick(rng, pal.wood + [pal.black]), (1, 1, 1), round_legs=rng.random() < 0.5)
    pl.box((-w / 2, -d / 2, 0.09), (w / 2, d / 2, seat_z - 0.1), SOFA, fab, tint)
    back_d = rng.uniform(0.16, 0.24)
    pl.box((-w / 2, -d / 2, seat_z - 0.1), (w / 2, -d / 2 + back_d, h), SOFA, fab, tint)
    for sx in (-1, 1):
        x0, x1 = (w / 2 - arm, w / 2) if sx > 0 else (-w / 2, -w / 2 + arm)
        pl.box((x0, -d / 2 + back_d, seat_z - 0.1), (x1, d / 2, seat_z + rng.uniform(0.14, 0.24)), SOFA, fab, tint)
    n = int(rng.integers(2, 4))
    xs = np.linspace(-w / 2 + arm, w / 2 - arm, n + 1)
    for k in range(n):
        ct = tint * rng.uniform(0.95, 1.05)
        pl.box((xs[k] + 0.005, -d / 2 + back_d, seat_z - 0.1), (xs[k + 1] - 0.005, d / 2 - 0.01, seat_z), SOFA, fab, ct)
        pl.box((xs[k] + 0.01, -d / 2 + back_d, seat_z), (xs[k + 1] - 0.01, -d / 2 + back_d + 0.15, h - 0.05), SOFA, fab, ct, R_local=rot_x(-0.12))
    if rng.random() < 0.6:
        pil = pick(rng, pal.fabric)
        for sx in (-1, 1):
            x = sx * (w / 2 - arm - 0.2)
            pl.box((x - 0.2, -d / 2 + back_d + 0.15, seat_z), (x + 0.2, -d / 2 + back_d + 0.27, seat_z + 0.38), SOFA, pil, jitter(rng, 0.15), R_local=rot_x(-0.2))


# -- tables and desks ----------------------------------------------------------------
def table(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    mat = pick(rng, pal.wood + pal.light_wood + [pal.white])
    tint = jitter(rng)
    t = rng.uniform(0.025, 0.05)
    if abs(w - d) < 0.05 and rng.random() < 0.6:
        pl.cyl((0, 0, h - t), w / 2, t, TABLE, mat, tint, segments=20)
        pl.cyl((0, 0, 0.03), 0.04, h - t - 0.03, TABLE, pick(rng, pal.metal + [mat]), segments=10)
        pl.cyl((0, 0, 0), w / 4, 0.03, TABLE, pick(rng, pal.metal + [mat]), segments=14)
        return
    pl.box((-w / 2, -d / 2, h - t), (w / 2, d / 2, h), TABLE, mat, tint)
    leg_mat = pick(rng, [mat, *pal.metal, pal.black])
    _legs(pl, w, d, h - t, rng.uniform(0.04, 0.1), rng.uniform(0.018, 0.03), TABLE, leg_mat, tint, round_legs=rng.random() < 0.4)
    if h > 0.6 and rng.random() < 0.6:
        pl.box((-w / 2 + 0.06, -d / 2 + 0.06, h - t - 0.08), (w / 2 - 0.06, -d / 2 + 0.08, h - t), TABLE, mat, tint)
        pl.box((-w / 2 + 0.06, d / 2 - 0.08, h - t - 0.08), (w / 2 - 0.06, d / 2 - 0.06, h - t), TABLE, mat, tint)
    if h < 0.55 and rng.random() < 0.5:
        pl.box((-w / 2 + 0.06, -d / 2 + 0.06, 0.1), (w / 2 - 0.06, d / 2 - 0.06, 0.12), TABLE, mat, tint)


def desk(pl: Placer, rng, pal: Palette, w, d, h, *, props: bool = True) -> None:
    mat = pick(rng, pal.wood + pal.light_wood + [pal.white] + pal.paint)
    tint = jitter(rng)
    t = 0.03
    pl.box((-w / 2, -d / 2, h - t), (w / 2, d / 2, h), DESK, mat, tint)
    if rng.random() < 0.5:
        for sx in (-1, 1):
            x = sx * (w / 2 - 0.011)
            pl.box((x - 0.011, -d / 2, 0), (x + 0.011, d / 2, h - t), DESK, mat, tint)
    else:
        _legs(pl, w, d, h - t, 0.04, 0.02, DESK, pick(rng, pal.metal + [pal.black]), (1, 1, 1), round_legs=False)
    pl.box((-w / 2 + 0.03, -d / 2 + 0.02, h - 0.35), (w / 2 - 0.03, -d / 2 + 0.04, h - t), DESK, mat, tint)
    if rng.random() < 0.6 and w > 0.9:
        side = rng.choice([-1, 1])
        x0, x1 = (w / 2 - 0.45, w / 2 - 0.03) if side > 0 else (-w / 2 + 0.03, -w / 2 + 0.45)
        pl.box((x0, -d / 2 + 0.05, 0.05), (x1, d / 2 - 0.04, h - t), DESK, mat, tint)
        fronts(pl, DESK, x0, x1, 0.05, h - t, d / 2 - 0.04, int(rng.integers(2, 4)), 1, mat, tint, pick(rng, pal.metal), rng, drawers=True)
    if props and rng.random() < 0.7:
        mx = rng.uniform(-w / 4, w / 4)
        pl.box((mx - 0.1, -d / 2 + 0.1, h), (mx + 0.1, -d / 2 + 0.25, h + 0.015), PROP, pal.black)
        pl.box((mx - 0.015, -d / 2 + 0.15, h), (mx + 0.015, -d / 2 + 0.17, h + 0.12), PROP, pal.black)
        mw = rng.uniform(0.24, 0.3)
        pl.box((mx - mw, -d / 2 + 0.13, h + 0.1), (mx + mw, -d / 2 + 0.16, h + 0.1 + mw * 1.15), PROP, pal.black)
        pl.quad((mx - mw + 0.01, -d / 2 + 0.161, h + 0.1 + mw * 1.15 - 0.01), (2 * mw - 0.02, 0, 0), (0, 0, -(mw * 1.15 - 0.02)), PROP, pal.screen, stretch=True)
        pl.box((mx - 0.22, 0.0, h), (mx + 0.22, 0.14, h + 0.02), PROP, pick(rng, [pal.black, pal.white]))
    if props and rng.random() < 0.4:
        bx = rng.uniform(-w / 2 + 0.15, w / 2 - 0.15)
        for k in range(int(rng.integers(1, 4))):
            th = rng.uniform(0.02, 0.05)
            z = h + 0.04 * k
            pl.box((bx - 0.11, d / 2 - 0.3, z), (bx + 0.11, d / 2 - 0.05, z + th), PROP, pick(rng, pal.books))


# -- beds and storage ---------------------------------------------------------------
def bed(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    frame = pick(rng, pal.wood + pal.light_wood + [pal.white] + pal.fabric)
    ft = jitter(rng)
    _legs(pl, w, d, 0.12, 0.05, 0.03, BED, frame, ft, round_legs=False)
    pl.box((-w / 2, -d / 2, 0.12), (w / 2, d / 2, 0.34), BED, frame, ft)
    pl.box((-w / 2 + 0.02, -d / 2 + 0.05, 0.34), (w / 2 - 0.02, d / 2 - 0.02, 0.56), BED, pal.mattress, jitter(rng, 0.03))
    blanket = pick(rng, pal.fabric)
    bt = jitter(rng, 0.15)
    y0 = -d / 2 + rng.uniform(0.45, 0.7)
    pl.box((-w / 2 - 0.01, y0, 0.56), (w / 2 + 0.01, d / 2, 0.6), BED, blanket, bt)
    pl.box((-w / 2 - 0.03, y0, 0.3), (-w / 2 - 0.01, d / 2, 0.6), BED, blanket, bt)
    pl.box((w / 2 + 0.01, y0, 0.3), (w / 2 + 0.03, d / 2, 0.6), BED, blanket, bt)
    pl.box((-w / 2 - 0.01, d / 2, 0.3), (w / 2 + 0.01, d / 2 + 0.02, 0.6), BED, blanket, bt)
    n_pillows = 1 if w < 1.2 else 2
    pil = pick(rng, pal.fabric + [pal.mattress])
    pt = jitter(rng, 0.1)
    for k in range(n_pillows):
        x = (k + 0.5) / n_pillows * w - w / 2
        pl.ellipsoid((x, -d / 2 + 0.28, 0.62), (w / n_pillows / 2 - 0.06, 0.18, 0.07), BED, pil, pt)
    hb = h
    pl.box((-w / 2 - 0.03, -d / 2 - 0.0, 0.0), (w / 2 + 0.03, -d / 2 + 0.06, hb), BED, frame, ft)


def cabinet(pl: Placer, rng, pal: Palette, w, d, h, *, kind: str = "sideboard", mat: int | None = None, tint=None) -> None:
    mat = pick(rng, pal.wood + pal.light_wood + [pal.white] + pal.paint) if mat is None else mat
    tint = jitter(rng) if tint is None else tint
    handle = pick(rng, pal.metal + [pal.black])
    plinth = 0.08 if kind in ("wardrobe", "kitchen", "sideboard", "filing") else 0.0
    if kind == "nightstand" or (kind == "sideboard" and rng.random() < 0.4):
        _legs(pl, w, d, 0.12, 0.03, 0.015, CABINET, mat, tint, round_legs=False)
        plinth = 0.12
    elif plinth > 0:
        pl.box((-w / 2 + 0.02, -d / 2, 0), (w / 2 - 0.02, d / 2 - 0.05, plinth), CABINET, pal.black if kind == "kitchen" else mat, tint)
    top = h - (0.0 if kind != "kitchen" else 0.0)
    pl.box((-w / 2, -d / 2, plinth), (w / 2, d / 2 - 0.02, top), CABINET, mat, tint)
    if kind == "wardrobe":
        cols, rows, drawers = (2 if w < 1.2 else 3), 1, False
    elif kind == "filing":
        cols, rows, drawers = 1, max(2, int(round((h - plinth) / 0.3))), True
    elif kind == "nightstand":
        cols, rows, drawers = 1, int(rng.integers(1, 3)), True
    elif kind == "upper":
        cols, rows, drawers = max(1, int(round(w / 0.5))), 1, False
    elif kind == "kitchen":
        cols = max(1, int(round(w / 0.55)))
        rows, drawers = (1, False) if rng.random() < 0.6 else (3, True)
    else:
        cols, rows, drawers = max(2, int(round(w / 0.5))), int(rng.integers(1, 3)), rng.random() < 0.4
    fronts(pl, CABINET, -w / 2 + 0.01, w / 2 - 0.01, plinth + 0.01, top - 0.01, d / 2 - 0.02, rows, cols, mat, tint * 1.02, handle, rng, drawers)


def bookshelf(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    mat = pick(rng, pal.wood + pal.light_wood + [pal.white, pal.black])
    tint = jitter(rng)
    t = 0.018
    pl.box((-w / 2, -d / 2, 0), (-w / 2 + t, d / 2, h), BOOKSHELF, mat, tint)
    pl.box((w / 2 - t, -d / 2, 0), (w / 2, d / 2, h), BOOKSHELF, mat, tint)
    pl.box((-w / 2, -d / 2, 0), (w / 2, -d / 2 + 0.008, h), BOOKSHELF, mat, tint * 0.9)
    n = max(2, int(round(h / rng.uniform(0.3, 0.4))))
    zs = np.linspace(0.05, h - t, n + 1)
    pl.box((-w / 2 + t, -d / 2, 0), (w / 2 - t, d / 2, 0.05), BOOKSHELF, mat, tint)
    for z in zs[1:]:
        pl.box((-w / 2 + t, -d / 2 + 0.008, z), (w / 2 - t, d / 2, z + t), BOOKSHELF, mat, tint)
    for k in range(n):
        z0, z1 = zs[k] + (t if k > 0 else 0.0), zs[k + 1]
        gap = z1 - z0
        x = -w / 2 + t + rng.uniform(0, 0.08)
        fill = rng.uniform(0.3, 0.98)
        while x < -w / 2 + t + fill * (w - 2 * t) - 0.02:
            bw = rng.uniform(0.015, 0.05)
            bh = gap * rng.uniform(0.55, 0.92)
            bd = min(d - 0.03, rng.uniform(0.14, 0.25))
            if rng.random() < 0.08:
                pl.box((x, -d / 2 + 0.01, z0), (min(x + 0.15, w / 2 - t), -d / 2 + 0.01 + bd, z0 + 0.04), BOOKSHELF, pick(rng, pal.books), jitter(rng, 0.2))
                x += 0.16
                continue
            pl.box((x, -d / 2 + 0.01, z0), (x + bw, -d / 2 + 0.01 + bd, z0 + bh), BOOKSHELF, pick(rng, pal.books), jitter(rng, 0.25))
            x += bw + rng.uniform(0.0, 0.004)


# -- kitchen and bathroom -------------------------------------------------------------
def refrigerator(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    mat = pick(rng, [pal.white, pal.steel, pal.black])
    tint = jitter(rng, 0.03)
    pl.box((-w / 2, -d / 2, 0.02), (w / 2, d / 2 - 0.05, h), FRIDGE, mat, tint)
    split = h * rng.uniform(0.3, 0.4) if rng.random() < 0.7 else None
    handle = pick(rng, pal.metal)
    if split is None:
        for sx in (-1, 1):
            a, b = (0.003, w / 2) if sx > 0 else (-w / 2, -0.003)
            pl.box((a, d / 2 - 0.05, 0.04), (b, d / 2, h - 0.01), FRIDGE, mat, tint)
            hx = 0.04 * sx
            pl.box((hx - 0.01, d / 2, h * 0.35), (hx + 0.01, d / 2 + 0.04, h * 0.75), FRIDGE, handle)
    else:
        pl.box((-w / 2, d / 2 - 0.05, 0.04), (w / 2, d / 2, split - 0.003), FRIDGE, mat, tint)
        pl.box((-w / 2, d / 2 - 0.05, split + 0.003), (w / 2, d / 2, h - 0.01), FRIDGE, mat, tint)
        hx = w / 2 - 0.06
        pl.box((hx - 0.01, d / 2, split - 0.35), (hx + 0.01, d / 2 + 0.04, split - 0.08), FRIDGE, handle)
        pl.box((hx - 0.01, d / 2, split + 0.08), (hx + 0.01, d / 2 + 0.04, split + 0.5), FRIDGE, handle)


def basin(pl: Placer, rng, pal: Palette, cx, cy, bw, bd, z_top, depth, mat, cls=SINK) -> None:
    """An open rectangular basin whose rim is at z_top, plus a faucet behind it."""
    t = 0.012
    z0 = z_top - depth
    pl.box((cx - bw / 2, cy - bd / 2, z0), (cx + bw / 2, cy + bd / 2, z0 + t), cls, mat)
    pl.box((cx - bw / 2, cy - bd / 2, z0), (cx - bw / 2 + t, cy + bd / 2, z_top + 0.005), cls, mat)
    pl.box((cx + bw / 2 - t, cy - bd / 2, z0), (cx + bw / 2, cy + bd / 2, z_top + 0.005), cls, mat)
    pl.box((cx - bw / 2, cy - bd / 2, z0), (cx + bw / 2, cy - bd / 2 + t, z_top + 0.005), cls, mat)
    pl.box((cx - bw / 2, cy + bd / 2 - t, z0), (cx + bw / 2, cy + bd / 2, z_top + 0.005), cls, mat)
    fm = pal.steel
    fy = cy - bd / 2 - 0.05
    pl.cyl((cx, fy, z_top), 0.018, rng.uniform(0.18, 0.3), cls, fm, segments=8)
    top = z_top + 0.2
    pl.box((cx - 0.012, fy, top - 0.03), (cx + 0.012, fy + rng.uniform(0.12, 0.2), top), cls, fm)


def counter_run(pl: Placer, rng, pal: Palette, w, d, h, *, sink_at: float | None, upper: bool, room_h: float) -> None:
    """A kitchen run: base cabinets, a counter top (with a sink opening), upper cabinets."""
    cab = pick(rng, pal.wood + pal.light_wood + [pal.white] + pal.paint)
    ct = jitter(rng)
    top_mat = pick(rng, [pal.white, pal.black, *pal.wood, pal.steel, pal.ceramic])
    n = max(1, int(round(w / rng.uniform(0.5, 0.65))))
    xs = np.linspace(-w / 2, w / 2, n + 1)
    for k in range(n):
        sub = Placer(pl.mb, 0, 0, 0)
        sub.R, sub.t = pl.R, pl.p(((xs[k] + xs[k + 1]) / 2, -0.02, 0))
        cabinet(sub, rng, pal, xs[k + 1] - xs[k], d - 0.04, h - 0.04, kind="kitchen", mat=cab, tint=ct)
    z0, z1 = h - 0.04, h
    if sink_at is None:
        pl.box((-w / 2, -d / 2, z0), (w / 2, d / 2, z1), COUNTER, top_mat)
    else:
        bw, bd = rng.uniform(0.4, 0.7), rng.uniform(0.36, 0.42)
        sx = float(np.clip(sink_at, -w / 2 + bw / 2 + 0.05, w / 2 - bw / 2 - 0.05))
        pl.box((-w / 2, -d / 2, z0), (sx - bw / 2, d / 2, z1), COUNTER, top_mat)
        pl.box((sx + bw / 2, -d / 2, z0), (w / 2, d / 2, z1), COUNTER, top_mat)
        pl.box((sx - bw / 2, -d / 2, z0), (sx + bw / 2, -bd / 2 + 0.04, z1), COUNTER, top_mat)
        pl.box((sx - bw / 2, bd / 2 + 0.04, z0), (sx + bw / 2, d / 2, z1), COUNTER, top_mat)
        basin(pl, rng, pal, sx, 0.04, bw, bd, z1, rng.uniform(0.16, 0.22), pal.steel)
    if upper:
        uz0 = rng.uniform(1.42, 1.55)
        uz1 = min(room_h - 0.05, uz0 + rng.uniform(0.6, 0.8))
        ud = rng.uniform(0.3, 0.36)
        m = max(1, int(round(w / 0.6)))
        us = np.linspace(-w / 2, w / 2, m + 1)
        for k in range(m):
            if rng.random() < 0.15:
                continue
            sub = Placer(pl.mb, 0, 0, 0)
            sub.R, sub.t = pl.R, pl.p(((us[k] + us[k + 1]) / 2, -d / 2 + ud / 2, uz0))
            cabinet(sub, rng, pal, us[k + 1] - us[k] - 0.004, ud, uz1 - uz0, kind="upper", mat=cab, tint=ct)


def toilet(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    c = pal.ceramic
    tank_d = rng.uniform(0.16, 0.22)
    pl.box((-w / 2, -d / 2, 0.4), (w / 2, -d / 2 + tank_d, h - 0.02), TOILET, c)
    pl.box((-w / 2 - 0.01, -d / 2, h - 0.02), (w / 2 + 0.01, -d / 2 + tank_d + 0.01, h), TOILET, c)
    pl.box((w / 2 - 0.08, -d / 2 + tank_d, h - 0.1), (w / 2 - 0.02, -d / 2 + tank_d + 0.02, h - 0.08), TOILET, pal.steel)
    by = -d / 2 + tank_d + (d - tank_d) / 2 - 0.02
    pl.cyl((0, by - 0.04, 0), 0.11, 0.3, TOILET, c, segments=12, radius_top=0.14)
    pl.ellipsoid((0, by, 0.33), (w / 2 - 0.02, (d - tank_d) / 2, 0.09), TOILET, c, rings=5, segments=14)
    seat = pick(rng, [c, pal.white, pal.black, *pal.light_wood])
    pl.cyl((0, by, 0.4), w / 2 - 0.02, 0.025, TOILET, seat, segments=14)
    if rng.random() < 0.5:
        pl.box((-w / 2 + 0.03, -d / 2 + tank_d + 0.01, 0.425), (w / 2 - 0.03, -d / 2 + tank_d + 0.035, 0.8), TOILET, seat)


def vanity(pl: Placer, rng, pal: Palette, w, d, h, *, room_h: float) -> None:
    """Bathroom sink: a cabinet with a counter top and a basin, or a pedestal sink; a mirror above."""
    if rng.random() < 0.65:
        cabinet(pl, rng, pal, w, d, h - 0.03, kind="sideboard")
        top = pick(rng, [pal.white, pal.ceramic, pal.black, *pal.wood])
        bw, bd = min(w - 0.15, rng.uniform(0.35, 0.5)), min(d - 0.12, rng.uniform(0.3, 0.38))
        pl.box((-w / 2, -d / 2, h - 0.03), (-bw / 2, d / 2, h), COUNTER, top)
        pl.box((bw / 2, -d / 2, h - 0.03), (w / 2, d / 2, h), COUNTER, top)
        pl.box((-bw / 2, -d / 2, h - 0.03), (bw / 2, -bd / 2 + 0.03, h), COUNTER, top)
        pl.box((-bw / 2, bd / 2 + 0.03, h - 0.03), (bw / 2, d / 2, h), COUNTER, top)
        basin(pl, rng, pal, 0, 0.03, bw, bd, h, 0.15, pal.ceramic)
    else:
        pl.cyl((0, -d / 4, 0), 0.08, h - 0.15, SINK, pal.ceramic, segments=10, radius_top=0.1)
        pl.box((-w / 2, -d / 2, h - 0.15), (w / 2, d / 2, h - 0.13), SINK, pal.ceramic)
        basin(pl, rng, pal, 0, 0.05, w - 0.04, d - 0.12, h, 0.13, pal.ceramic)
    mw = min(w, rng.uniform(0.5, 0.9))
    mz = h + rng.uniform(0.25, 0.4)
    mh = min(rng.uniform(0.5, 0.8), room_h - mz - 0.1)
    pl.box((-mw / 2, -d / 2, mz), (mw / 2, -d / 2 + 0.015, mz + mh), PROP, pal.mirror)


def bathtub(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    c = pal.ceramic
    t = 0.07
    pl.box((-w / 2, -d / 2, 0), (w / 2, d / 2, 0.12), BATHTUB, c)
    pl.box((-w / 2, -d / 2, 0.12), (-w / 2 + t, d / 2, h), BATHTUB, c)
    pl.box((w / 2 - t, -d / 2, 0.12), (w / 2, d / 2, h), BATHTUB, c)
    pl.box((-w / 2 + t, -d / 2, 0.12), (w / 2 - t, -d / 2 + t, h), BATHTUB, c)
    pl.box((-w / 2 + t, d / 2 - t, 0.12), (w / 2 - t, d / 2, h), BATHTUB, c)
    pl.cyl((-w / 2 + 0.15, -d / 2 + 0.02, h + 0.05), 0.015, 0.12, BATHTUB, pal.steel, axis=(0, 1, 0), segments=8)


def shower_curtain(pl: Placer, rng, pal: Palette, w, d, h, *, room_h: float) -> None:
    """A curtain on a rod along the open (front) side of a bathtub of size w x d."""
    rod_z = min(room_h - 0.1, rng.uniform(1.85, 2.05))
    y = d / 2 - 0.02
    pl.cyl((-w / 2, y, rod_z), 0.012, w, PROP, pal.steel, axis=(1, 0, 0), segments=6)
    frac = rng.uniform(0.35, 1.0)
    width = w * frac
    x0 = -w / 2 if rng.random() < 0.5 else w / 2 - width
    bottom = rng.uniform(0.25, 0.55)
    mat = pick(rng, pal.fabric + [pal.white])
    pl.sheet((x0, y, rod_z - 0.02), (width, 0, 0), (0, 0, bottom - rod_z + 0.02), 0.03, width / 0.15, SHOWER_CURTAIN, mat, jitter(rng, 0.2), columns=max(12, int(width / 0.03)), phase=rng.uniform(0, 6.3))


# -- wall-mounted -----------------------------------------------------------------
def picture(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    """Frame (or none, for posters) with a photograph stretched over the canvas. Local z from the bottom edge."""
    photo = pick(rng, pal.pictures)
    if rng.random() < 0.75:
        fw = rng.uniform(0.02, 0.05)
        fm = pick(rng, pal.wood + [pal.black, pal.white, *pal.metal])
        pl.box((-w / 2, -d / 2, 0), (w / 2, d / 2, fw), PICTURE, fm)
        pl.box((-w / 2, -d / 2, h - fw), (w / 2, d / 2, h), PICTURE, fm)
        pl.box((-w / 2, -d / 2, fw), (-w / 2 + fw, d / 2, h - fw), PICTURE, fm)
        pl.box((w / 2 - fw, -d / 2, fw), (w / 2, d / 2, h - fw), PICTURE, fm)
        m = fw + (rng.uniform(0.0, 0.06) if rng.random() < 0.5 else 0.0)
        if m > fw:
            pl.quad((-w / 2 + fw, d / 2 - 0.008, h - fw), (w - 2 * fw, 0, 0), (0, 0, -(h - 2 * fw)), PICTURE, pal.white)
        pl.quad((-w / 2 + m, d / 2 - 0.005, h - m), (w - 2 * m, 0, 0), (0, 0, -(h - 2 * m)), PICTURE, photo, stretch=True)
    else:
        pl.box((-w / 2, -d / 2, 0), (w / 2, -d / 2 + 0.003, h), PICTURE, pal.white)
        pl.quad((-w / 2, -d / 2 + 0.0035, h), (w, 0, 0), (0, 0, -h), PICTURE, photo, stretch=True)


def window(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    """Window in a wall (local z from the sill): frame bars, mullions, glass showing the outside, a sill."""
    fm = pick(rng, [pal.white, pal.white, *pal.wood, pal.black, *pal.metal])
    f = rng.uniform(0.04, 0.07)
    y0, y1 = -d / 2, d / 2
    pl.quad((-w / 2 + f, y0 + 0.005, h - f), (w - 2 * f, 0, 0), (0, 0, -(h - 2 * f)), WINDOW, pal.outside, stretch=True)
    pl.box((-w / 2, y0, 0), (w / 2, y1, f), WINDOW, fm)
    pl.box((-w / 2, y0, h - f), (w / 2, y1, h), WINDOW, fm)
    pl.box((-w / 2, y0, f), (-w / 2 + f, y1, h - f), WINDOW, fm)
    pl.box((w / 2 - f, y0, f), (w / 2, y1, h - f), WINDOW, fm)
    cols = int(rng.integers(1, 4)) if w > 0.9 else 1
    for k in range(1, cols):
        x = -w / 2 + w * k / cols
        pl.box((x - f / 2, y0, f), (x + f / 2, y1, h - f), WINDOW, fm)
    if rng.random() < 0.4:
        z = h * rng.uniform(0.55, 0.75)
        pl.box((-w / 2 + f, y0, z - f / 3), (w / 2 - f, y1, z + f / 3), WINDOW, fm)
    pl.box((-w / 2 - 0.05, y0, -0.03), (w / 2 + 0.05, y1 + rng.uniform(0.06, 0.16), 0.0), WINDOW, fm)


def curtains(pl: Placer, rng, pal: Palette, w, d, h, *, bottom: float, top: float) -> None:
    """Two curtain panels and a rod above a window of width w (local z from the window sill, from below top down to bottom)."""
    mat = pick(rng, pal.fabric)
    tint = jitter(rng, 0.15)
    rod_z = min(h + rng.uniform(0.08, 0.25), top - 0.05)
    extra = rng.uniform(0.15, 0.4)
    y = d / 2 + rng.uniform(0.08, 0.14)
    pl.cyl((-w / 2 - extra - 0.05, y, rod_z + 0.03), 0.012, w + 2 * extra + 0.1, PROP, pick(rng, pal.metal + [pal.black]), axis=(1, 0, 0), segments=6)
    for sx in (-1, 1):
        pw = extra + rng.uniform(0.05, 0.35) * w / 2
        x0 = -w / 2 - extra if sx < 0 else w / 2 + extra - pw
        pl.sheet((x0, y, rod_z), (pw, 0, 0), (0, 0, bottom - rod_z), rng.uniform(0.02, 0.04), pw / rng.uniform(0.1, 0.16), CURTAIN, mat, tint, columns=max(10, int(pw / 0.025)), phase=rng.uniform(0, 6.3))


def door(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    """A closed door in a wall: frame, panel (optionally with insets), a lever handle."""
    mat = pick(rng, [pal.white, pal.white, *pal.wood, *pal.light_wood, *pal.paint])
    tint = jitter(rng, 0.05)
    fr = pick(rng, [mat, pal.white])
    a = 0.07
    pl.box((-w / 2 - a, -d / 2, 0), (-w / 2, d / 2 + 0.015, h + a), DOOR, fr)
    pl.box((w / 2, -d / 2, 0), (w / 2 + a, d / 2 + 0.015, h + a), DOOR, fr)
    pl.box((-w / 2, -d / 2, h), (w / 2, d / 2 + 0.015, h + a), DOOR, fr)
    pl.box((-w / 2 + 0.003, -d / 2, 0.005), (w / 2 - 0.003, d / 2, h - 0.003), DOOR, mat, tint)
    if rng.random() < 0.5:
        for z0, z1 in ((0.15, h * 0.45), (h * 0.52, h - 0.15)):
            pl.box((-w / 2 + 0.12, d / 2, z0), (w / 2 - 0.12, d / 2 + 0.008, z1), DOOR, mat, tint * 0.97)
    hm = pick(rng, pal.metal)
    hx = (w / 2 - 0.07) * rng.choice([-1, 1])
    pl.cyl((hx, d / 2, 1.0), 0.028, 0.012, DOOR, hm, axis=(0, 1, 0), segments=8)
    pl.cyl((hx, d / 2 + 0.012, 1.0), 0.009, 0.05, DOOR, hm, axis=(0, 1, 0), segments=6)
    pl.box((hx - 0.12 * np.sign(hx), d / 2 + 0.05, 0.99), (hx, d / 2 + 0.066, 1.01), DOOR, hm)


# -- clutter and props -----------------------------------------------------------------
def clutter(pl: Placer, rng, pal: Palette, w, d, h, *, kind: str) -> None:
    """Other furniture: stools, side tables, ottomans, storage boxes, cube shelves, bins, baskets."""
    if kind == "stool":
        mat = pick(rng, pal.wood + pal.metal)
        pl.cyl((0, 0, h - 0.04), w / 2, 0.04, OTHER, pick(rng, pal.wood + pal.fabric + pal.leather), jitter(rng), segments=14)
        for k in range(4):
            a = np.pi / 4 + k * np.pi / 2
            x, y = 0.7 * w / 2 * np.cos(a), 0.7 * w / 2 * np.sin(a)
            pl.cyl((x * 1.15, y * 1.15, 0), 0.014, h - 0.04, OTHER, mat, segments=6)
    elif kind == "side_table":
        mat = pick(rng, pal.wood + pal.light_wood + [pal.white, pal.black])
        pl.box((-w / 2, -d / 2, h - 0.03), (w / 2, d / 2, h), OTHER, mat, jitter(rng))
        _legs(pl, w, d, h - 0.03, 0.03, 0.015, OTHER, mat, jitter(rng), round_legs=rng.random() < 0.5)
        if rng.random() < 0.5:
            pl.box((-w / 2 + 0.03, -d / 2 + 0.03, 0.15), (w / 2 - 0.03, d / 2 - 0.03, 0.17), OTHER, mat)
    elif kind == "ottoman":
        mat = pick(rng, pal.fabric + pal.leather)
        if rng.random() < 0.5:
            pl.cyl((0, 0, 0), w / 2, h, OTHER, mat, jitter(rng), segments=16)
        else:
            pl.box((-w / 2, -d / 2, 0.04), (w / 2, d / 2, h), OTHER, mat, jitter(rng))
            _legs(pl, w, d, 0.04, 0.04, 0.015, OTHER, pick(rng, pal.wood), (1, 1, 1), round_legs=True)
    elif kind == "boxes":
        z = 0.0
        for _ in range(int(rng.integers(1, 4))):
            bw, bd, bh = w * rng.uniform(0.7, 1.0), d * rng.uniform(0.7, 1.0), rng.uniform(0.2, 0.4)
            a = rng.uniform(-0.2, 0.2)
            c, s_ = abs(np.cos(a)), abs(np.sin(a))
            f = min(1.0, w / (bw * c + bd * s_), d / (bw * s_ + bd * c))
            bw, bd = bw * f, bd * f
            R = rot_z(a)
            pl.box((-bw / 2, -bd / 2, z), (bw / 2, bd / 2, z + bh), OTHER, pal.cardboard, jitter(rng, 0.1), R_local=R)
            z += bh
    elif kind == "cube_shelf":
        mat = pick(rng, [pal.white, pal.black, *pal.light_wood])
        t = 0.018
        nx, nz = max(1, int(round(w / 0.35))), max(1, int(round(h / 0.35)))
        for i in range(nx + 1):
            x = -w / 2 + i * (w - t) / nx
            pl.box((x, -d / 2, 0), (x + t, d / 2, h), OTHER, mat)
        for j in range(nz + 1):
            z = j * (h - t) / nz
            pl.box((-w / 2, -d / 2, z), (w / 2, d / 2, z + t), OTHER, mat)
        pl.box((-w / 2, -d / 2, 0), (w / 2, -d / 2 + 0.005, h), OTHER, mat)
        for i in range(nx):
            for j in range(nz):
                if rng.random() < 0.5:
                    x0 = -w / 2 + i * (w - t) / nx + t + 0.01
                    z0 = j * (h - t) / nz + t
                    pl.box((x0, -d / 2 + 0.02, z0), (x0 + (w - t) / nx - t - 0.02, d / 2 - 0.01, z0 + (h - t) / nz - t - 0.02), OTHER, pick(rng, pal.fabric + [pal.cardboard]), jitter(rng, 0.2))
    elif kind == "bin":
        pl.cyl((0, 0, 0), w / 2 * 0.88, h, OTHER, pick(rng, pal.metal + [pal.black, pal.white]), jitter(rng), segments=14, radius_top=w / 2 * 0.97)
    else:
        pl.cyl((0, 0, 0), w / 2, h, OTHER, pick(rng, pal.fabric + [pal.white]), jitter(rng, 0.2), segments=14)
        pl.ellipsoid((0, 0, h), (w / 2 * 0.9, w / 2 * 0.9, 0.06), OTHER, pick(rng, pal.fabric), jitter(rng, 0.2))


def tv(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    """A flat screen on a stand (local z from the surface it stands on)."""
    pl.box((-0.12, -0.08, 0), (0.12, 0.08, 0.015), PROP, pal.black)
    pl.box((-0.02, -0.02, 0.015), (0.02, 0.0, 0.12), PROP, pal.black)
    pl.box((-w / 2, -0.03, 0.08), (w / 2, 0.0, 0.08 + h), PROP, pal.black)
    pl.quad((-w / 2 + 0.01, 0.001, 0.08 + h - 0.01), (w - 0.02, 0, 0), (0, 0, -(h - 0.02)), PROP, pal.screen, stretch=True)


def floor_lamp(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    m = pick(rng, pal.metal + [pal.black])
    pl.cyl((0, 0, 0), 0.14, 0.03, PROP, m, segments=12)
    pl.cyl((0, 0, 0.03), 0.012, h - 0.33, PROP, m, segments=6)
    pl.cyl((0, 0, h - 0.32), 0.2, 0.3, PROP, pal.lamp, segments=14, caps=False, radius_top=0.13)


def plant(pl: Placer, rng, pal: Palette, w, d, h) -> None:
    pot = pick(rng, [pal.ceramic, pal.white, pal.black, pal.cardboard])
    ph = rng.uniform(0.2, 0.4)
    pl.cyl((0, 0, 0), w / 2 * 0.7, ph, PROP, pot, segments=12, radius_top=w / 2 * 0.85)
    for _ in range(int(rng.integers(2, 5))):
        c = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), ph + rng.uniform(0.1, max(0.11, h - ph - 0.1)))
        r = rng.uniform(0.08, max(0.09, w / 2 - 0.07))
        pl.ellipsoid(c, (r, r, r * rng.uniform(0.8, 1.4)), PROP, pal.plant, jitter(rng, 0.15))


def ceiling_lamp(pl: Placer, rng, pal: Palette, room_h: float) -> None:
    """A fixture under the ceiling (local origin below its centre)."""
    if rng.random() < 0.5:
        r = rng.uniform(0.12, 0.25)
        pl.cyl((0, 0, room_h - 0.06), r, 0.06, PROP, pal.lamp, segments=16)
    else:
        pl.cyl((0, 0, room_h - 0.5), 0.006, 0.5, PROP, pal.black, segments=4)
        pl.cyl((0, 0, room_h - 0.7), 0.22, 0.2, PROP, pal.lamp, segments=14, caps=False, radius_top=0.08)
