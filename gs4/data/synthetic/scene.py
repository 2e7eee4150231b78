"""Procedural indoor scenes: the room shell, materials, furniture layout and lights.

``build_scene(seed, room)`` is deterministic. World frame: z up, the floor at z = 0, the
room spanning [0, X] x [0, Y] x [0, H]. Walls are numbered 0..3 (y = 0, x = X, y = Y,
x = 0); an object placed against wall k has its back (local -y) on the wall.
Furniture is placed as oriented rectangles with height ranges and never intersects
(separating-axis test) except parts of one group that are built together.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from gs4.data.synthetic import materials as mt
from gs4.data.synthetic import objects as ob
from gs4.data.synthetic.mesh import MeshArrays, MeshBuilder
from gs4.errors import ConfigError

GRID_RES = 0.05  # metres per cell of the camera free-space grid
CAMERA_CLEARANCE = 0.4  # metres kept between the camera path and furniture / walls


@dataclass(frozen=True)
class Light:
    position: np.ndarray  # [3] world metres
    color: np.ndarray  # [3] linear radiant intensity per channel
    shadows: bool


@dataclass
class Footprint:
    """An oriented rectangle on the floor with a height range."""

    cx: float
    cy: float
    hw: float
    hd: float
    yaw: float
    z0: float
    z1: float
    solid: bool = True  # the camera must keep clear of it
    group: int = -1  # footprints of one group (a window and its curtains) may overlap each other

    def corners(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        loc = np.array([[-self.hw, -self.hd], [self.hw, -self.hd], [self.hw, self.hd], [-self.hw, self.hd]])
        return loc @ np.array([[c, s], [-s, c]]) + np.array([self.cx, self.cy])

    def overlaps(self, other: "Footprint", margin: float = 0.01) -> bool:
        if self.z1 <= other.z0 + 1e-6 or other.z1 <= self.z0 + 1e-6:
            return False
        a, b = self.corners(), other.corners()
        for poly in (a, b):
            for k in range(4):
                e = poly[(k + 1) % 4] - poly[k]
                axis = np.array([-e[1], e[0]]) / max(np.linalg.norm(e), 1e-12)
                pa, pb = a @ axis, b @ axis
                if pa.max() + margin <= pb.min() or pb.max() + margin <= pa.min():
                    return False
        return True


@dataclass
class Scene:
    """Everything needed to render frames of one procedural room."""

    seed: int
    room: str
    size: tuple[float, float, float]  # X, Y, H metres
    mesh: MeshArrays
    library: mt.MaterialLibrary
    lights: list[Light]
    ambient: np.ndarray  # [3]
    free: np.ndarray  # [GY, GX] bool: cells where the camera may be
    interest: np.ndarray  # [P, 3] points worth looking at
    interest_weight: np.ndarray  # [P] how much the camera likes looking at each
    footprints: list[Footprint] = field(default_factory=list)


# -- walls --------------------------------------------------------------------------
def wall_frame(k: int, X: float, Y: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(start point [2], tangent [2], inward normal [2], length) of wall k."""
    if k == 0:
        return np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), X
    if k == 1:
        return np.array([X, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), Y
    if k == 2:
        return np.array([X, Y]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), X
    return np.array([0.0, Y]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), Y


class Layout:
    """Room bounds, placed footprints and the placement helpers."""

    def __init__(self, X: float, Y: float, H: float, rng: np.random.Generator) -> None:
        self.X, self.Y, self.H = X, Y, H
        self.rng = rng
        self.placed: list[Footprint] = []

    def inside(self, fp: Footprint) -> bool:
        c = fp.corners()
        return bool((c[:, 0] >= -1e-3).all() and (c[:, 0] <= self.X + 1e-3).all() and (c[:, 1] >= -1e-3).all() and (c[:, 1] <= self.Y + 1e-3).all())

    def fits(self, fp: Footprint, margin: float = 0.02) -> bool:
        return self.inside(fp) and not any(fp.overlaps(o, margin) for o in self.placed)

    def wall_length(self, k: int) -> float:
        return wall_frame(k, self.X, self.Y)[3]

    def at_wall(self, k: int, s: float, w: float, d: float, z0: float, z1: float, gap: float = 0.005, solid: bool = True) -> Footprint:
        start, tangent, normal, _ = wall_frame(k, self.X, self.Y)
        p = start + tangent * s + normal * (d / 2 + gap)
        yaw = float(np.arctan2(-normal[0], normal[1]))
        return Footprint(float(p[0]), float(p[1]), w / 2, d / 2, yaw, z0, z1, solid)

    def try_wall(self, w, d, z0, z1, *, walls=None, tries: int = 40, corner: bool = False, gap: float = 0.005, solid: bool = True, margin: float = 0.02) -> tuple[Footprint, int, float] | None:
        walls = list(range(4)) if walls is None else list(walls)
        for _ in range(tries):
            k = int(self.rng.choice(walls))
            L = self.wall_length(k)
            if w > L - 0.02:
                continue
            if corner:
                s = w / 2 + 0.01 if self.rng.random() < 0.5 else L - w / 2 - 0.01
            else:
                s = self.rng.uniform(w / 2 + 0.01, L - w / 2 - 0.01)
            fp = self.at_wall(k, s, w, d, z0, z1, gap, solid)
            if self.fits(fp, margin):
                return fp, k, s
        return None

    def try_free(self, w, d, z0, z1, *, tries: int = 40, yaw: float | None = None, region=None, margin: float = 0.05) -> Footprint | None:
        x0, y0, x1, y1 = region if region is not None else (0.0, 0.0, self.X, self.Y)
        for _ in range(tries):
            a = yaw if yaw is not None else float(self.rng.choice([0, np.pi / 2, np.pi, -np.pi / 2]) + self.rng.normal(0, 0.15))
            fp = Footprint(self.rng.uniform(x0, x1), self.rng.uniform(y0, y1), w / 2, d / 2, a, z0, z1)
            if self.fits(fp, margin):
                return fp
        return None

    def add(self, fp: Footprint) -> Footprint:
        self.placed.append(fp)
        return fp


def offset_fp(fp: Footprint, local_x: float, local_y: float, w: float, d: float, yaw_add: float, z0: float, z1: float) -> Footprint:
    """A footprint at a point of another's local frame, turned by yaw_add."""
    c, s = np.cos(fp.yaw), np.sin(fp.yaw)
    x = fp.cx + c * local_x - s * local_y
    y = fp.cy + s * local_x + c * local_y
    return Footprint(float(x), float(y), w / 2, d / 2, fp.yaw + yaw_add, z0, z1)


# -- materials -----------------------------------------------------------------------
_WALL_COLORS = [(0.93, 0.92, 0.88), (0.9, 0.9, 0.9), (0.85, 0.82, 0.75), (0.78, 0.84, 0.86), (0.86, 0.8, 0.72), (0.72, 0.78, 0.7), (0.95, 0.93, 0.85), (0.8, 0.76, 0.8), (0.66, 0.7, 0.76)]
_FABRIC_COLORS = [(0.55, 0.55, 0.58), (0.3, 0.35, 0.5), (0.62, 0.5, 0.38), (0.2, 0.22, 0.25), (0.7, 0.66, 0.58), (0.5, 0.25, 0.22), (0.32, 0.45, 0.35), (0.8, 0.78, 0.72), (0.45, 0.3, 0.45), (0.75, 0.6, 0.35), (0.25, 0.4, 0.55)]
_WOODS = [((0.35, 0.2, 0.1), (0.55, 0.36, 0.2)), ((0.45, 0.3, 0.18), (0.7, 0.52, 0.33)), ((0.25, 0.14, 0.08), (0.42, 0.26, 0.15)), ((0.5, 0.38, 0.24), (0.72, 0.6, 0.42))]
_LIGHT_WOODS = [((0.62, 0.5, 0.35), (0.85, 0.74, 0.56)), ((0.7, 0.58, 0.42), (0.9, 0.82, 0.66))]


def _choice(rng, items):
    return items[int(rng.integers(len(items)))]


def build_library(rng: np.random.Generator, room: str) -> tuple[mt.MaterialLibrary, ob.Palette, dict]:
    """A scene's materials: furniture palette plus the shell (walls, floor, ceiling)."""
    lib = mt.MaterialLibrary()
    M = mt.Material

    def add(name, tex, **kw):
        return lib.add(M(name, **kw), tex)

    woods = [add("wood", mt.tex_wood(rng, *_choice(rng, _WOODS)), tile_m=rng.uniform(0.6, 1.2), specular=0.08, shininess=30) for _ in range(2)]
    light_woods = [add("light_wood", mt.tex_wood(rng, *_choice(rng, _LIGHT_WOODS)), tile_m=rng.uniform(0.6, 1.2), specular=0.06, shininess=30)]
    fabrics = []
    for _ in range(4):
        col = np.clip(np.asarray(_choice(rng, _FABRIC_COLORS)) * rng.uniform(0.85, 1.15, 3), 0, 1)
        tex = mt.tex_fabric(rng, col, threads=int(rng.integers(24, 64))) if rng.random() < 0.7 else mt.tex_carpet(rng, col)
        fabrics.append(add("fabric", tex, tile_m=rng.uniform(0.15, 0.4)))
    leather = [add("leather", mt.tex_leather(rng, _choice(rng, [(0.3, 0.18, 0.1), (0.12, 0.11, 0.1), (0.55, 0.4, 0.28)])), tile_m=0.5, specular=0.25, shininess=25, ir_dark=0.05)]
    paints = [add("paint", mt.tex_paint(rng, np.clip(np.asarray(_choice(rng, _FABRIC_COLORS + _WALL_COLORS)) * rng.uniform(0.9, 1.1, 3), 0, 1)), tile_m=1.0, specular=0.1, shininess=40) for _ in range(2)]
    white = add("white", mt.tex_paint(rng, (0.9, 0.9, 0.88)), tile_m=1.0, specular=0.1, shininess=40)
    metals = [add("metal", mt.tex_metal(rng, c), tile_m=0.4, specular=0.6, shininess=60, ir_dark=0.12) for c in ((0.7, 0.7, 0.72), (0.45, 0.45, 0.47))]
    black = add("black", mt.tex_paint(rng, (0.1, 0.1, 0.11), 0.05), tile_m=1.0, specular=0.3, shininess=50, ir_dark=0.15)
    ceramic = add("ceramic", mt.tex_paint(rng, (0.93, 0.93, 0.92), 0.01), tile_m=1.0, specular=0.5, shininess=80)
    books = [add("books", mt.tex_books(rng), tile_m=rng.uniform(0.3, 0.6)) for _ in range(2)] + [add("book_cover", mt.tex_paint(rng, rng.uniform(0.15, 0.8, 3), 0.05), tile_m=0.3)]
    screen = add("screen", mt.tex_screen(rng), specular=0.9, shininess=120, ir_dark=0.35)
    mirror = add("mirror", mt.tex_paint(rng, (0.55, 0.57, 0.6), 0.01), specular=1.0, shininess=200, glass=True)
    outside = add("outside", mt.tex_outside_view(rng), emissive=rng.uniform(1.2, 3.0), glass=True)
    names = list(rng.permutation(mt.PHOTO_PICTURES))[:6]
    pictures = [add("photo", mt.photo_square(n, rng), specular=0.15, shininess=60) for n in names]
    mattress = add("mattress", mt.tex_fabric(rng, (0.92, 0.92, 0.9), threads=64), tile_m=0.3)
    lamp = add("lamp", mt.tex_paint(rng, (1.0, 0.97, 0.9), 0.01), emissive=rng.uniform(2.0, 4.0))
    plant = add("plant", mt.tex_carpet(rng, (0.2, 0.4, 0.15)), tile_m=0.2)
    cardboard = add("cardboard", mt.tex_plaster(rng, (0.65, 0.5, 0.33)), tile_m=0.5)
    carpets = [add("carpet", mt.tex_carpet(rng, np.clip(np.asarray(_choice(rng, _FABRIC_COLORS)) * 0.9, 0, 1)), tile_m=0.4) for _ in range(2)]
    steel = add("steel", mt.tex_metal(rng, (0.75, 0.76, 0.78)), tile_m=0.3, specular=0.8, shininess=90, ir_dark=0.15)
    pal = ob.Palette(woods, light_woods, fabrics, leather, paints, white, metals, black, ceramic, books, screen, mirror, outside, pictures, mattress, lamp, plant, cardboard, carpets, steel)

    wall_col = np.clip(np.asarray(_choice(rng, _WALL_COLORS)) * rng.uniform(0.95, 1.05, 3), 0, 1)
    wall = add("wall", mt.tex_plaster(rng, wall_col) if rng.random() < 0.5 else mt.tex_paint(rng, wall_col), tile_m=rng.uniform(1.0, 2.0), specular=0.03)
    shell = {"walls": [wall] * 4, "ceiling": add("ceiling", mt.tex_plaster(rng, (0.95, 0.95, 0.94)), tile_m=1.5)}
    if room in ("living_room", "office", "studio") and rng.random() < 0.25:
        brick = add("brick", mt.tex_photo_surface(rng, "brick.png", _choice(rng, [(0.7, 0.38, 0.28), (0.8, 0.78, 0.74), (0.55, 0.5, 0.48)])), tile_m=rng.uniform(1.0, 1.6))
        shell["walls"][int(rng.integers(4))] = brick
    if room == "bathroom" or (room == "kitchen" and rng.random() < 0.3):
        tile_col = np.clip(np.asarray(_choice(rng, [(0.92, 0.92, 0.9), (0.7, 0.8, 0.85), (0.85, 0.82, 0.75), (0.4, 0.5, 0.55)])) * rng.uniform(0.95, 1.05, 3), 0, 1)
        tiles = add("wall_tiles", mt.tex_tiles(rng, tile_col, (0.75, 0.75, 0.72), n=int(rng.choice([4, 8])), jitter=0.03), tile_m=rng.uniform(0.4, 0.8), specular=0.4, shininess=80)
        shell["walls"] = [tiles if rng.random() < 0.8 else wall for _ in range(4)]
    shell["backsplash"] = add("backsplash", mt.tex_tiles(rng, rng.uniform(0.5, 0.95, 3), (0.85, 0.85, 0.82), n=8, jitter=0.05), tile_m=0.6, specular=0.4, shininess=80)
    if room in ("kitchen", "bathroom"):
        kind = rng.choice(["tiles", "tiles", "stone"])
    elif room == "classroom":
        kind = rng.choice(["lino", "tiles", "carpet"])
    elif room == "bedroom":
        kind = rng.choice(["planks", "carpet"])
    else:
        kind = rng.choice(["planks", "planks", "carpet", "tiles", "stone"])
    if kind == "planks":
        floor = add("floor_planks", mt.tex_planks(rng, *_choice(rng, _WOODS + _LIGHT_WOODS), planks=int(rng.choice([4, 6, 8]))), tile_m=rng.uniform(0.9, 1.4), specular=0.12, shininess=40)
    elif kind == "carpet":
        floor = add("floor_carpet", mt.tex_carpet(rng, np.clip(np.asarray(_choice(rng, _FABRIC_COLORS)) * rng.uniform(0.8, 1.1), 0, 1)), tile_m=0.5)
    elif kind == "tiles":
        floor = add("floor_tiles", mt.tex_tiles(rng, rng.uniform(0.35, 0.9, 3) * np.array([1.0, 0.97, 0.92]), (0.5, 0.5, 0.48), n=int(rng.choice([2, 4])), jitter=0.05), tile_m=rng.uniform(0.6, 1.2), specular=0.3, shininess=60)
    elif kind == "stone":
        floor = add("floor_stone", mt.tex_photo_surface(rng, "gravel.png", rng.uniform(0.5, 0.8, 3)), tile_m=rng.uniform(0.6, 1.0), specular=0.15)
    else:
        floor = add("floor_lino", mt.tex_plaster(rng, rng.uniform(0.45, 0.75, 3)), tile_m=1.0, specular=0.2, shininess=40)
    shell["floor"] = floor
    lib.finalize()
    return lib, pal, shell


# -- room recipes --------------------------------------------------------------------
_ROOM_SIZES = {
    "living_room": ((3.8, 6.5), (3.5, 5.5), (2.5, 3.0)),
    "bedroom": ((3.2, 5.0), (3.0, 4.5), (2.4, 2.8)),
    "office": ((3.5, 6.5), (3.2, 5.5), (2.5, 3.0)),
    "classroom": ((6.5, 8.5), (5.5, 7.5), (2.8, 3.3)),
    "kitchen": ((3.0, 5.0), (2.8, 4.5), (2.4, 2.8)),
    "bathroom": ((2.4, 3.6), (2.2, 3.2), (2.3, 2.7)),
    "studio": ((6.0, 8.0), (5.0, 6.5), (2.6, 3.0)),
}


class _Builder:
    """Holds the layout, mesh builder and palette while a room is furnished."""

    def __init__(self, rng, room, X, Y, H, lib, pal, shell) -> None:
        self.rng, self.room = rng, room
        self.X, self.Y, self.H = X, Y, H
        self.lay = Layout(X, Y, H, rng)
        self.mb = MeshBuilder(lib.tile_sizes, rng)
        self.pal, self.shell = pal, shell
        self.lights: list[Light] = []
        self.interest: list[np.ndarray] = []
        self.interest_w: list[float] = []
        self.essential = True  # the room's defining furniture is placed without the free-space check

    def keeps_space(self, fp: Footprint, share: float = 0.12) -> bool:
        """Would the camera still have a walkable region of >= share of the floor with fp added?"""
        if self.essential:
            return True
        free = _free_cells(self.X, self.Y, self.lay.placed + [fp], CAMERA_CLEARANCE)
        return free.mean() >= share

    def look(self, point: np.ndarray, weight: float | None = None) -> None:
        """A point the camera may look at; the room's defining furniture draws the eye most."""
        self.interest.append(point)
        self.interest_w.append((3.0 if self.essential else 1.0) if weight is None else weight)

    # an object: reserve its footprint, draw it, remember where it is
    def put(self, fp: Footprint, fn, *args, z_base: float = 0.0, **kw) -> ob.Placer:
        self.lay.add(fp)
        pl = ob.Placer(self.mb, fp.cx, fp.cy, fp.yaw, z_base)
        fn(pl, self.rng, self.pal, *args, **kw)
        self.look(np.array([fp.cx, fp.cy, (fp.z0 + fp.z1) / 2]))
        return pl

    def shell_mesh(self) -> None:
        X, Y, H, mb = self.X, self.Y, self.H, self.mb
        mb.new_object()
        mb.quad((0, 0, 0), (X, 0, 0), (0, Y, 0), ob.FLOOR, self.shell["floor"])
        mb.new_object()
        mb.quad((0, 0, H), (0, Y, 0), (X, 0, 0), ob.PROP, self.shell["ceiling"])
        for k in range(4):
            start, tangent, _, L = wall_frame(k, X, Y)
            mb.new_object()
            p0 = np.array([start[0], start[1], 0.0])
            mb.quad(p0, (0, 0, H), (tangent[0] * L, tangent[1] * L, 0), ob.WALL, self.shell["walls"][k])
            if self.room != "bathroom" or self.rng.random() < 0.3:
                fp = self.lay.at_wall(k, L / 2, L, 0.015, 0.0, 0.09, gap=0.0, solid=False)
                pl = ob.Placer(mb, fp.cx, fp.cy, fp.yaw)
                pl.box((-L / 2, -0.0075, 0), (L / 2, 0.0075, 0.09), ob.WALL, self.pal.white)

    # shared pieces of every recipe
    def doors(self, n: int = 1) -> None:
        for _ in range(n):
            w, h = self.rng.uniform(0.78, 0.92), self.rng.uniform(2.0, 2.1)
            got = self.lay.try_wall(w + 0.16, 0.9, 0.0, h + 0.08, gap=0.0, solid=False)
            if got is None:
                continue
            fp, k, s = got
            self.lay.add(fp)
            panel = self.lay.at_wall(k, s, w, 0.04, 0.0, h, gap=0.0)
            pl = ob.Placer(self.mb, panel.cx, panel.cy, panel.yaw)
            ob.door(pl, self.rng, self.pal, w, 0.04, h)
            self.look(np.array([panel.cx, panel.cy, 1.0]), 0.7)

    def add_windows(self, n: int, sill=(0.75, 1.0), curtain_p: float = 0.0, walls=None) -> None:
        for _ in range(n):
            sz = self.rng.uniform(*sill)
            h = min(self.rng.uniform(1.0, 1.6), self.H - sz - 0.25)
            w = self.rng.uniform(0.7, 1.8) if self.room != "bathroom" else self.rng.uniform(0.5, 0.9)
            if h < 0.4:
                continue
            got = self.lay.try_wall(w + 0.1, 0.2, sz - 0.05, sz + h, walls=walls, gap=0.0, solid=False)
            if got is None:
                continue
            fp, k, s = got
            self.lay.add(fp)
            wfp = self.lay.at_wall(k, s, w, 0.06, sz, sz + h, gap=0.0)
            pl = ob.Placer(self.mb, wfp.cx, wfp.cy, wfp.yaw, sz)
            ob.window(pl, self.rng, self.pal, w, 0.06, h)
            self.look(np.array([wfp.cx, wfp.cy, sz + h / 2]), 1.0)
            start, tangent, normal, _ = wall_frame(k, self.X, self.Y)
            centre = start + tangent * s + normal * 0.5
            power = self.rng.uniform(1.0, 3.5) * w * h
            self.lights.append(Light(np.array([centre[0], centre[1], sz + h * 0.6]), power * np.array([0.95, 0.98, 1.05]), True))
            if self.rng.random() < curtain_p:
                self.curtains_for(k, s, w, h, sz, fp)

    def curtains_for(self, k, s, w, h, sz, zone: Footprint) -> None:
        for long in (True, False) if self.rng.random() < 0.65 else (False,):
            z0 = 0.0 if long else sz - 0.15
            fp = self.lay.at_wall(k, s, w + 0.9, 0.2, z0, min(self.H, sz + h + 0.3), gap=0.0, solid=long)
            if self.lay.inside(fp) and not any(fp.overlaps(o, 0.0) for o in self.lay.placed if o is not zone):
                zone.group = fp.group = len(self.lay.placed)
                self.lay.add(fp)
                wfp = self.lay.at_wall(k, s, w, 0.06, sz, sz + h, gap=0.0)
                pl = ob.Placer(self.mb, wfp.cx, wfp.cy, wfp.yaw, sz)
                ob.curtains(pl, self.rng, self.pal, w, 0.06, h, bottom=-sz + 0.02 if long else -0.12, top=self.H - sz)
                return

    def pictures(self, n: int, z_range=(1.2, 1.8)) -> None:
        for _ in range(n):
            w = self.rng.uniform(0.3, 1.2)
            h = w * self.rng.uniform(0.6, 1.4) if self.rng.random() < 0.7 else w * self.rng.uniform(1.2, 1.5)
            h = min(h, 1.0)
            zc = self.rng.uniform(*z_range)
            z0 = max(0.9, zc - h / 2)
            if z0 + h > self.H - 0.15:
                continue
            got = self.lay.try_wall(w, 0.04, z0, z0 + h, gap=0.0, solid=False, margin=0.05)
            if got is None:
                continue
            fp, _, _ = got
            self.put(fp, ob.picture, w, 0.04, h, z_base=z0)

    def ceiling_lights(self) -> None:
        area = self.X * self.Y
        n = int(np.clip(round(area / 9), 1, 4))
        nx = int(np.clip(round(np.sqrt(n * self.X / self.Y)), 1, n))
        ny = int(np.ceil(n / nx))
        warm = self.rng.uniform(0.0, 1.0)
        col = np.array([1.0, 0.9 - 0.12 * warm, 0.8 - 0.3 * warm])
        for i in range(nx):
            for j in range(ny):
                x = (i + 0.5) / nx * self.X + self.rng.normal(0, 0.15)
                y = (j + 0.5) / ny * self.Y + self.rng.normal(0, 0.15)
                pl = ob.Placer(self.mb, x, y, 0.0)
                pendant = self.rng.random() < 0.5 and self.H > 2.6
                if pendant:
                    pl.cyl((0, 0, self.H - 0.5), 0.006, 0.5, ob.PROP, self.pal.black, segments=4)
                    pl.cyl((0, 0, self.H - 0.7), 0.22, 0.2, ob.PROP, self.pal.lamp, segments=14, caps=False, radius_top=0.08)
                    z = self.H - 0.66
                else:
                    pl.cyl((0, 0, self.H - 0.06), self.rng.uniform(0.12, 0.25), 0.06, ob.PROP, self.pal.lamp, segments=16)
                    z = self.H - 0.2
                self.lights.append(Light(np.array([x, y, z]), self.rng.uniform(1.5, 3.5) * col * area / n / 6, True))

    def clutter(self, n: int) -> None:
        kinds = ["stool", "side_table", "ottoman", "boxes", "cube_shelf", "bin", "basket"]
        dims = {"stool": (0.35, 0.35, (0.45, 0.75)), "side_table": (0.45, 0.45, (0.45, 0.65)), "ottoman": (0.5, 0.5, (0.35, 0.45)), "boxes": (0.45, 0.35, (0.3, 0.4)), "cube_shelf": (0.75, 0.35, (0.75, 1.45)), "bin": (0.3, 0.3, (0.3, 0.5)), "basket": (0.4, 0.4, (0.35, 0.55))}
        for _ in range(n):
            kind = _choice(self.rng, kinds)
            bw, bd, hr = dims[kind]
            s = self.rng.uniform(0.85, 1.2)
            w, d, h = bw * s, bd * s, self.rng.uniform(*hr)
            if kind in ("stool", "bin", "basket"):
                d = w
            if self.rng.random() < 0.6:
                got = self.lay.try_wall(w, d, 0.0, h, margin=0.05)
                fp = got[0] if got else None
            else:
                fp = self.lay.try_free(w, d, 0.0, h, margin=0.3)
            if fp is not None and self.keeps_space(fp):
                self.put(fp, ob.clutter, w, d, h, kind=kind)

    def props(self, lamp_p: float = 0.4, plant_p: float = 0.4) -> None:
        if self.rng.random() < lamp_p:
            h = self.rng.uniform(1.4, 1.7)
            got = self.lay.try_wall(0.4, 0.4, 0.0, h, corner=True)
            if got and self.keeps_space(got[0]):
                fp = got[0]
                self.put(fp, ob.floor_lamp, 0.4, 0.4, h)
                self.lights.append(Light(np.array([fp.cx, fp.cy, h - 0.2]), self.rng.uniform(0.3, 0.8) * np.array([1.0, 0.85, 0.65]), False))
        if self.rng.random() < plant_p:
            w, h = self.rng.uniform(0.35, 0.6), self.rng.uniform(0.6, 1.4)
            got = self.lay.try_wall(w, w, 0.0, h, corner=self.rng.random() < 0.6)
            if got and self.keeps_space(got[0]):
                self.put(got[0], ob.plant, w, w, h)

    def rug(self, p: float) -> None:
        if self.rng.random() < p:
            w, d = self.rng.uniform(1.2, 2.4), self.rng.uniform(0.8, 1.8)
            cx, cy = self.X / 2 + self.rng.normal(0, 0.3), self.Y / 2 + self.rng.normal(0, 0.3)
            pl = ob.Placer(self.mb, cx, cy, float(self.rng.choice([0, np.pi / 2])))
            pl.box((-w / 2, -d / 2, 0.0), (w / 2, d / 2, 0.012), ob.FLOOR, ob.pick(self.rng, self.pal.carpet), ob.jitter(self.rng, 0.1))

    # groups
    def dining(self, n_chairs: int, region=None) -> None:
        w = self.rng.uniform(0.8, 1.8)
        d = self.rng.uniform(0.75, 1.0) if w > 1.0 else w
        h = self.rng.uniform(0.72, 0.77)
        cw = self.rng.uniform(0.42, 0.5)
        cd = cw * self.rng.uniform(0.95, 1.1)
        ch = self.rng.uniform(0.82, 0.98)
        full = Footprint(0, 0, w / 2 + cd + 0.1, d / 2 + cd + 0.1, 0, 0.0, ch)
        for _ in range(30):
            fp = self.lay.try_free(w + 2 * cd + 0.2, d + 2 * cd + 0.2, 0.0, ch, tries=1, region=region, margin=0.15)
            if fp is None:
                continue
            full = fp
            break
        else:
            return
        if not self.keeps_space(full):
            return
        tfp = Footprint(full.cx, full.cy, w / 2, d / 2, full.yaw, 0.0, h)
        self.put(tfp, ob.table, w, d, h)
        seats = []
        per_side = max(1, int(w // 0.6))
        for k in range(per_side):
            x = (k + 0.5) / per_side * w - w / 2
            seats += [(x, d / 2 + cd / 2 + 0.05, np.pi), (x, -d / 2 - cd / 2 - 0.05, 0.0)]
        if w > 1.2:
            seats += [(w / 2 + cd / 2 + 0.05, 0.0, np.pi / 2), (-w / 2 - cd / 2 - 0.05, 0.0, -np.pi / 2)]
        order = self.rng.permutation(len(seats))
        for i in order[:n_chairs]:
            x, y, a = seats[i]
            cfp = offset_fp(tfp, x, y, cw, cd, a + self.rng.normal(0, 0.12), 0.0, ch)
            if self.lay.fits(cfp, 0.01):
                self.put(cfp, ob.chair, cw, cd, ch)

    def desk_set(self, walls=None, free: bool = False) -> Footprint | None:
        w, d, h = self.rng.uniform(1.0, 1.6), self.rng.uniform(0.55, 0.8), self.rng.uniform(0.72, 0.76)
        cw, cd, ch = self.rng.uniform(0.45, 0.6), self.rng.uniform(0.45, 0.6), self.rng.uniform(0.85, 1.1)
        got = None if free else self.lay.try_wall(w, d + cd + 0.2, 0.0, ch, walls=walls)
        if got is None:
            return None
        fp, k, s = got
        if not self.keeps_space(fp):
            return None
        dfp = self.lay.at_wall(k, s, w, d, 0.0, h + 0.5)
        self.put(dfp, ob.desk, w, d, h)
        for jitter in (0.3, 0.0):
            cfp = offset_fp(dfp, self.rng.uniform(-0.2, 0.2) * jitter, d / 2 + cd / 2 + self.rng.uniform(0.05, 0.15), cw, cd, np.pi + self.rng.normal(0, jitter), 0.0, ch)
            if self.lay.fits(cfp, 0.0):
                self.put(cfp, ob.chair, cw, cd, ch)
                break
        return dfp

    def sofa_set(self) -> None:
        w, d, h = self.rng.uniform(1.6, 2.4), self.rng.uniform(0.8, 1.0), self.rng.uniform(0.75, 0.9)
        got = self.lay.try_wall(w, d, 0.0, h)
        if got is None:
            return
        fp, k, s = got
        self.put(fp, ob.sofa, w, d, h)
        tw, td, th = min(w - 0.3, self.rng.uniform(0.8, 1.3)), self.rng.uniform(0.45, 0.7), self.rng.uniform(0.38, 0.48)
        tfp = offset_fp(fp, 0.0, d / 2 + td / 2 + self.rng.uniform(0.35, 0.5), tw, td, 0.0, 0.0, th)
        if self.lay.fits(tfp):
            self.put(tfp, ob.table, tw, td, th)
            for side in self.rng.permutation([-1, 1])[: int(self.rng.integers(0, 3))]:
                aw = self.rng.uniform(0.7, 0.9)
                afp = offset_fp(tfp, side * (tw / 2 + aw / 2 + 0.35), 0.0, aw, aw, side * np.pi / 2 + self.rng.normal(0, 0.2), 0.0, self.rng.uniform(0.75, 0.9))
                if self.lay.fits(afp) and self.keeps_space(afp):
                    self.put(afp, ob.armchair, aw, aw, afp.z1)
        opposite = (k + 2) % 4
        cw, cd, chh = self.rng.uniform(1.2, 2.0), self.rng.uniform(0.4, 0.5), self.rng.uniform(0.45, 0.65)
        got = self.lay.try_wall(cw, cd, 0.0, chh + 0.8, walls=[opposite])
        if got:
            cfp = got[0]
            cfp.z1 = chh + 0.8
            self.put(cfp, ob.cabinet, cw, cd, chh, kind="sideboard")
            tvw = min(cw - 0.1, self.rng.uniform(0.8, 1.4))
            pl = ob.Placer(self.mb, cfp.cx, cfp.cy, cfp.yaw, chh)
            ob.tv(pl, self.rng, self.pal, tvw, 0.05, tvw * 9 / 16)

    def bookshelves(self, n: int) -> None:
        for _ in range(n):
            w, d, h = self.rng.uniform(0.6, 1.2), self.rng.uniform(0.28, 0.4), self.rng.uniform(1.0, min(2.2, self.H - 0.2))
            got = self.lay.try_wall(w, d, 0.0, h)
            if got and self.keeps_space(got[0]):
                self.put(got[0], ob.bookshelf, w, d, h)

    def cabinets(self, n: int, kinds=("sideboard", "wardrobe", "filing")) -> None:
        dims = {"sideboard": ((1.0, 2.0), (0.4, 0.5), (0.6, 0.9)), "wardrobe": ((0.8, 1.6), (0.5, 0.62), (1.8, 2.2)), "filing": ((0.4, 0.5), (0.5, 0.62), (0.7, 1.3)), "nightstand": ((0.4, 0.55), (0.35, 0.45), (0.45, 0.6))}
        for _ in range(n):
            kind = _choice(self.rng, list(kinds))
            wr, dr, hr = dims[kind]
            w, d, h = self.rng.uniform(*wr), self.rng.uniform(*dr), self.rng.uniform(*hr)
            h = min(h, self.H - 0.15)
            got = self.lay.try_wall(w, d, 0.0, h)
            if got and self.keeps_space(got[0]):
                self.put(got[0], ob.cabinet, w, d, h, kind=kind)

    def bed_set(self) -> None:
        single = self.rng.random() < 0.35
        w = self.rng.uniform(0.9, 1.05) if single else self.rng.uniform(1.35, 1.8)
        d, h = self.rng.uniform(1.95, 2.15), self.rng.uniform(0.9, 1.25)
        got = self.lay.try_wall(w + 1.2, d, 0.0, h, tries=60) or self.lay.try_wall(w + 0.1, d, 0.0, h, tries=60)
        if got is None:
            return
        _, k, s = got
        fp = self.lay.at_wall(k, s, w, d, 0.0, h)
        self.put(fp, ob.bed, w, d, h)
        nw, nd, nh = self.rng.uniform(0.4, 0.55), self.rng.uniform(0.35, 0.45), self.rng.uniform(0.45, 0.6)
        for side in (-1, 1):
            if self.rng.random() < 0.75:
                nfp = self.lay.at_wall(k, s + side * (w / 2 + 0.06 + nw / 2), nw, nd, 0.0, nh)
                if self.lay.fits(nfp):
                    self.put(nfp, ob.cabinet, nw, nd, nh, kind="nightstand")

    def kitchen(self, upper_p: float = 0.85) -> None:
        runs = 2 if self.rng.random() < 0.5 else 1
        k0 = int(self.rng.integers(4))
        sink_done = False
        fridge_done = False
        for r in range(runs):
            k = (k0 + r) % 4
            L = self.lay.wall_length(k)
            d, h = self.rng.uniform(0.6, 0.65), self.rng.uniform(0.88, 0.92)
            fw, fd, fh = self.rng.uniform(0.6, 0.9), self.rng.uniform(0.62, 0.75), self.rng.uniform(1.7, 1.95)
            start = d + 0.01 if r == 1 else 0.01
            want_fridge = not fridge_done
            length = self.rng.uniform(0.55, 0.9) * (L - start) - (fw if want_fridge else 0.0)
            if length < 1.0:
                continue
            s = start + length / 2
            fp = self.lay.at_wall(k, s, length, d, 0.0, 2.3)
            if not self.lay.fits(fp):
                continue
            self.lay.add(fp)
            pl = ob.Placer(self.mb, fp.cx, fp.cy, fp.yaw)
            sink_at = self.rng.uniform(-length / 3, length / 3) if not sink_done else None
            ob.counter_run(pl, self.rng, self.pal, length, d, h, sink_at=sink_at, upper=self.rng.random() < upper_p, room_h=self.H)
            bs = self.lay.at_wall(k, s, length, 0.004, h, 1.42, gap=0.0, solid=False)
            pb = ob.Placer(self.mb, bs.cx, bs.cy, bs.yaw, h)
            if self.rng.random() < 0.6:
                pb.quad((-length / 2, -0.0015, 1.42 - h), (length, 0, 0), (0, 0, -(1.42 - h)), ob.WALL, self.shell["backsplash"])
            self.look(np.array([fp.cx, fp.cy, h]))
            sink_done = sink_done or sink_at is not None
            if want_fridge:
                ffp = self.lay.at_wall(k, start + length + 0.02 + fw / 2, fw, fd, 0.0, fh)
                if self.lay.fits(ffp):
                    self.put(ffp, ob.refrigerator, fw, fd, fh)
                    fridge_done = True
        if not fridge_done:
            fw, fd, fh = self.rng.uniform(0.6, 0.8), self.rng.uniform(0.62, 0.72), self.rng.uniform(1.7, 1.9)
            got = self.lay.try_wall(fw, fd, 0.0, fh, corner=True)
            if got:
                self.put(got[0], ob.refrigerator, fw, fd, fh)

    def bathroom(self) -> None:
        if self.rng.random() < 0.95:
            w, d, h = self.rng.uniform(1.4, 1.75), self.rng.uniform(0.7, 0.8), self.rng.uniform(0.5, 0.6)
            got = self.lay.try_wall(w, d, 0.0, 2.0, corner=True, tries=60)
            if got:
                fp, _, _ = got
                fp.z1 = 2.05
                pl = self.put(fp, ob.bathtub, w, d, h)
                if self.rng.random() < 0.95:
                    ob.shower_curtain(pl, self.rng, self.pal, w, d, h, room_h=self.H)
                    self.interest_w[-1] = 4.0  # bathtub and shower curtain: the rarest classes
        tw, td, th = self.rng.uniform(0.36, 0.42), self.rng.uniform(0.62, 0.72), self.rng.uniform(0.72, 0.82)
        got = self.lay.try_wall(tw + 0.35, td + 0.2, 0.0, th, tries=80) or self.lay.try_wall(tw, td, 0.0, th, tries=80)
        if got:
            _, k, s = got
            self.put(self.lay.at_wall(k, s, tw, td, 0.0, th), ob.toilet, tw, td, th)
        vw, vd, vh = self.rng.uniform(0.5, 1.2), self.rng.uniform(0.42, 0.55), self.rng.uniform(0.8, 0.88)
        got = self.lay.try_wall(vw, vd, 0.0, 1.9, tries=80) or self.lay.try_wall(0.5, 0.45, 0.0, 1.9, tries=80)
        if got:
            fp = got[0]
            vw, vd = fp.hw * 2, fp.hd * 2
            self.put(fp, ob.vanity, vw, vd, vh, room_h=self.H)
        if self.rng.random() < 0.4:
            self.cabinets(1, kinds=("nightstand",))

    def classroom(self) -> None:
        rows, cols = int(self.rng.integers(3, 6)), int(self.rng.integers(3, 5))
        dw, dd, dh = self.rng.uniform(0.6, 1.2), self.rng.uniform(0.5, 0.6), self.rng.uniform(0.7, 0.76)
        cw, cd, ch = 0.42, 0.42, self.rng.uniform(0.8, 0.9)
        front = int(self.rng.integers(4))
        start, tangent, normal, L = wall_frame(front, self.X, self.Y)
        depth_total = self.lay.wall_length((front + 1) % 4)
        pitch = dd + cd + self.rng.uniform(0.5, 0.8)
        col_pitch = dw + self.rng.uniform(0.55, 0.9)
        width_total = cols * col_pitch
        if width_total > L - 0.6:
            cols = max(1, int((L - 0.6) // col_pitch))
            width_total = cols * col_pitch
        yaw = float(np.arctan2(-normal[0], normal[1]))
        self.desk_set(walls=[front])
        for i in range(rows):
            off = 1.6 + i * pitch
            if off + pitch > depth_total - 0.4:
                break
            for j in range(cols):
                s = (L - width_total) / 2 + (j + 0.5) * col_pitch
                p = start + tangent * s + normal * off
                dfp = Footprint(float(p[0]), float(p[1]), dw / 2, dd / 2, yaw + np.pi, 0.0, dh)
                if not self.lay.fits(dfp):
                    continue
                self.put(dfp, ob.desk, dw, dd, dh, props=False)
                cp = p + normal * (dd / 2 + cd / 2 + 0.03)
                cfp = Footprint(float(cp[0]), float(cp[1]), cw / 2, cd / 2, yaw + np.pi + self.rng.normal(0, 0.15), 0.0, ch)
                if self.lay.fits(cfp, 0.0):
                    self.put(cfp, ob.chair, cw, cd, ch)
        p = start + tangent * (L / 2) + normal * 0.01
        wb_fp = Footprint(float(p[0]), float(p[1]), 1.0, 0.02, yaw, 0.9, 2.1, solid=False)
        if self.lay.fits(wb_fp, 0.0):
            self.lay.add(wb_fp)
            wb = ob.Placer(self.mb, wb_fp.cx, wb_fp.cy, yaw, 0.9)
            wb.box((-1.0, -0.01, 0.0), (1.0, 0.01, 1.2), ob.PICTURE, self.pal.white)
            wb.box((-1.0, 0.01, -0.03), (1.0, 0.06, 0.0), ob.PICTURE, self.pal.metal[0])


def _furnish(b: _Builder) -> None:
    rng, room = b.rng, b.room
    b.doors(2 if room == "classroom" and rng.random() < 0.5 else 1)
    if room == "living_room":
        b.sofa_set()
        b.essential = False
        b.bookshelves(int(rng.integers(1, 3)))
        b.add_windows(int(rng.integers(1, 3)), curtain_p=0.85)
        if rng.random() < 0.35:
            b.dining(int(rng.integers(2, 5)))
        b.pictures(int(rng.integers(1, 5)))
        b.clutter(int(rng.integers(1, 4)))
        b.props(0.5, 0.5)
        b.rug(0.6)
    elif room == "bedroom":
        b.bed_set()
        b.essential = False
        if rng.random() < 0.8:
            b.cabinets(1, kinds=("wardrobe",))
        if rng.random() < 0.75:
            b.desk_set()
        b.add_windows(1 + int(rng.random() < 0.3), curtain_p=0.9)
        if rng.random() < 0.4:
            b.cabinets(1, kinds=("sideboard",))
        if rng.random() < 0.35:
            b.bookshelves(1)
        b.pictures(int(rng.integers(1, 4)))
        b.clutter(int(rng.integers(0, 3)))
        b.props(0.3, 0.3)
        b.rug(0.4)
    elif room == "office":
        b.desk_set()
        b.essential = False
        for _ in range(int(rng.integers(1, 5))):
            b.desk_set()
        b.bookshelves(int(rng.integers(1, 4)))
        b.cabinets(int(rng.integers(1, 4)), kinds=("filing", "sideboard", "wardrobe"))
        if rng.random() < 0.4:
            b.dining(int(rng.integers(2, 6)))
        b.add_windows(int(rng.integers(1, 3)), curtain_p=0.35)
        b.pictures(int(rng.integers(1, 4)))
        b.clutter(int(rng.integers(1, 4)))
        b.props(0.2, 0.5)
    elif room == "classroom":
        b.classroom()
        b.essential = False
        b.add_windows(int(rng.integers(2, 5)), curtain_p=0.4)
        b.bookshelves(int(rng.integers(0, 3)))
        b.cabinets(int(rng.integers(1, 3)), kinds=("sideboard", "wardrobe", "filing"))
        b.pictures(int(rng.integers(2, 6)))
        b.clutter(int(rng.integers(1, 3)))
    elif room == "kitchen":
        b.kitchen()
        b.essential = False
        if rng.random() < 0.7:
            b.dining(int(rng.integers(2, 5)))
        b.add_windows(1, sill=(0.95, 1.15), curtain_p=0.3)
        if rng.random() < 0.3:
            b.cabinets(1, kinds=("sideboard", "wardrobe"))
        b.pictures(int(rng.integers(0, 3)))
        b.clutter(int(rng.integers(1, 3)))
        b.props(0.0, 0.4)
    elif room == "bathroom":
        b.bathroom()
        b.essential = False
        if rng.random() < 0.6:
            b.add_windows(1, sill=(1.2, 1.5))
        if rng.random() < 0.35:
            b.pictures(1, z_range=(1.3, 1.7))
        if rng.random() < 0.5:
            b.clutter(1)
    elif room == "studio":
        b.kitchen(upper_p=0.7)
        b.sofa_set()
        b.bed_set()
        b.essential = False
        b.dining(int(rng.integers(2, 5)))
        b.desk_set()
        b.bookshelves(int(rng.integers(1, 3)))
        b.add_windows(int(rng.integers(2, 4)), curtain_p=0.8)
        if rng.random() < 0.5:
            b.cabinets(1, kinds=("wardrobe", "sideboard"))
        b.pictures(int(rng.integers(2, 5)))
        b.clutter(int(rng.integers(1, 4)))
        b.props(0.5, 0.6)
        b.rug(0.5)
    else:
        raise ConfigError(f"synthetic scene: unknown room type {room!r}")


def _free_cells(X: float, Y: float, placed: list[Footprint], clearance: float) -> np.ndarray:
    """[GY, GX] bool: the largest connected region at least `clearance` from walls and solid furniture."""
    gx, gy = int(np.ceil(X / GRID_RES)), int(np.ceil(Y / GRID_RES))
    xs = (np.arange(gx) + 0.5) * GRID_RES
    ys = (np.arange(gy) + 0.5) * GRID_RES
    P = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)  # [GY*GX, 2]
    blocked = np.zeros(len(P), dtype=bool)
    for fp in placed:
        if not fp.solid or fp.z0 > 1.8:
            continue
        c, s = np.cos(fp.yaw), np.sin(fp.yaw)
        d = P - np.array([fp.cx, fp.cy])
        lx = np.abs(d[:, 0] * c + d[:, 1] * s)
        ly = np.abs(-d[:, 0] * s + d[:, 1] * c)
        blocked |= (lx <= fp.hw) & (ly <= fp.hd)
    blocked = blocked.reshape(gy, gx)
    blocked[0, :] = blocked[-1, :] = blocked[:, 0] = blocked[:, -1] = True
    dist = ndimage.distance_transform_edt(~blocked) * GRID_RES
    free = dist >= clearance
    lab, n = ndimage.label(free)
    if n > 1:
        sizes = ndimage.sum(free, lab, index=np.arange(1, n + 1))
        free = lab == (1 + int(np.argmax(sizes)))
    return free


def build_scene(seed: int, room: str) -> Scene:
    """The furnished, lit room for this seed and room type (deterministic)."""
    if room not in _ROOM_SIZES:
        raise ConfigError(f"synthetic scene: unknown room type {room!r}; allowed: {', '.join(_ROOM_SIZES)}")
    rng = np.random.default_rng([seed, 0x5CE7E])
    (xr, yr, hr) = _ROOM_SIZES[room]
    X, Y, H = rng.uniform(*xr), rng.uniform(*yr), rng.uniform(*hr)
    lib, pal, shell = build_library(rng, room)
    b = _Builder(rng, room, X, Y, H, lib, pal, shell)
    b.shell_mesh()
    _furnish(b)
    b.ceiling_lights()
    free = _free_cells(X, Y, b.lay.placed, CAMERA_CLEARANCE)
    centre = np.array([X / 2, Y / 2, 1.0])
    direct = sum(float(light.color.mean()) / float(np.sum((light.position - centre) ** 2)) for light in b.lights)
    ambient = rng.uniform(0.1, 0.25) * direct * np.array([1.0, 1.0, 1.02])  # stands in for light bounced off the room
    for k in range(4):
        start, tangent, normal, L = wall_frame(k, X, Y)
        for s in (0.25, 0.5, 0.75):
            p = start + tangent * L * s
            b.look(np.array([p[0], p[1], rng.uniform(0.6, 1.4)]), 0.35)
    return Scene(seed, room, (X, Y, H), b.mb.finish(), lib, b.lights, ambient, free, np.stack(b.interest), np.array(b.interest_w), b.lay.placed)
