"""A triangle-mesh builder with per-face class, material, tint and texture axes.

Every face carries what the shader needs to look up its texture without per-vertex UVs:
a texture coordinate of a world point p on face f is ``((p - origin_f) . axis_u_f,
(p - origin_f) . axis_v_f)`` in texture tiles (one tile = one texture image). Tiling faces
get axes of unit length divided by the material's tile size; stretched faces (photos on
pictures, the view through a window) get axes that map the face onto [0, 1]^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rot_z(yaw: float) -> np.ndarray:
    """[3, 3] rotation about +z (world up) by yaw radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    """[3, 3] rotation about +x by angle radians."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass
class MeshArrays:
    """The finished mesh (T faces, P vertices)."""

    vertices: np.ndarray  # [P, 3] float64
    triangles: np.ndarray  # [T, 3] int64
    face_class: np.ndarray  # [T] int64, 255 = outside the 20 classes
    face_material: np.ndarray  # [T] int64 index into the material library
    face_tint: np.ndarray  # [T, 3] float32 multiplier of the texture colour
    face_origin: np.ndarray  # [T, 3] float32
    face_axis_u: np.ndarray  # [T, 3] float32 (tiles per metre along u)
    face_axis_v: np.ndarray  # [T, 3] float32
    face_object: np.ndarray  # [T] int64 object instance id


class MeshBuilder:
    """Accumulates quads, boxes, cylinders and sheets; ``finish()`` gives MeshArrays."""

    def __init__(self, tile_sizes: np.ndarray, rng: np.random.Generator) -> None:
        self._tile = np.asarray(tile_sizes, dtype=np.float64)  # [M] metres per texture tile
        self._rng = rng
        self._verts: list[np.ndarray] = []
        self._tris: list[np.ndarray] = []
        self._attrs: list[tuple] = []
        self._nv = 0
        self.object_id = 0

    def new_object(self) -> int:
        """Start a new object instance; later faces carry its id."""
        self.object_id += 1
        return self.object_id

    def _push(self, verts: np.ndarray, tris: np.ndarray, cls: int, mat: int, tint, origin, axu, axv) -> None:
        n = len(tris)
        self._verts.append(np.asarray(verts, dtype=np.float64))
        self._tris.append(np.asarray(tris, dtype=np.int64) + self._nv)
        self._nv += len(verts)
        tint = np.broadcast_to(np.asarray(tint, dtype=np.float32), (n, 3))
        origin = np.broadcast_to(np.asarray(origin, dtype=np.float32), (n, 3))
        axu = np.broadcast_to(np.asarray(axu, dtype=np.float32), (n, 3))
        axv = np.broadcast_to(np.asarray(axv, dtype=np.float32), (n, 3))
        self._attrs.append((np.full(n, cls), np.full(n, mat), tint, origin, axu, axv, np.full(n, self.object_id)))

    def quad(self, p0, eu, ev, cls: int, mat: int, tint=(1.0, 1.0, 1.0), *, stretch: bool = False) -> None:
        """Parallelogram p0, p0+eu, p0+eu+ev, p0+ev (each [3]).

        stretch=True maps the face onto one texture (u along eu, v along ev, the image's
        top-left at p0); otherwise the texture tiles at the material's size, grain along
        the longer edge, from a random offset.
        """
        p0, eu, ev = (np.asarray(a, dtype=np.float64) for a in (p0, eu, ev))
        verts = np.stack([p0, p0 + eu, p0 + eu + ev, p0 + ev])
        tris = np.array([[0, 1, 2], [0, 2, 3]])
        if stretch:
            axu = eu / max(float(eu @ eu), 1e-12)
            axv = ev / max(float(ev @ ev), 1e-12)
            origin = p0
        else:
            lu, lv = np.linalg.norm(eu), np.linalg.norm(ev)
            du = eu / max(lu, 1e-12)
            dv = ev / max(lv, 1e-12)
            if lv > lu:
                du, dv = dv, du
            tile = self._tile[mat]
            axu, axv = du / tile, dv / tile
            origin = p0 - self._rng.uniform(0, 4 * tile, size=3)
        self._push(verts, tris, cls, mat, tint, origin, axu, axv)

    def box(self, center, half, cls: int, mat: int, tint=(1.0, 1.0, 1.0), R: np.ndarray | None = None, *, skip_bottom: bool = False) -> None:
        """Box of half-extents half [3] around center [3], rotated by R [3, 3] (local -> world)."""
        c = np.asarray(center, dtype=np.float64)
        h = np.asarray(half, dtype=np.float64)
        R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
        ax = [R[:, k] * h[k] for k in range(3)]  # world half-edge vectors
        faces = []
        for k in range(3):
            a, b = (k + 1) % 3, (k + 2) % 3
            for sign in (1.0, -1.0):
                if skip_bottom and k == 2 and sign < 0:
                    continue
                centre = c + sign * ax[k]
                ea, eb = (ax[a], ax[b]) if sign > 0 else (ax[b], ax[a])
                faces.append((centre - ea - eb, 2 * ea, 2 * eb))
        for p0, eu, ev in faces:
            self.quad(p0, eu, ev, cls, mat, tint)

    def cylinder(self, base, axis, radius: float, height: float, cls: int, mat: int, tint=(1.0, 1.0, 1.0), *, segments: int = 12, caps: bool = True, radius_top: float | None = None) -> None:
        """Cylinder (or cone frustum) from base [3] along unit axis [3]."""
        base = np.asarray(base, dtype=np.float64)
        axis = np.asarray(axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        rt = radius if radius_top is None else radius_top
        helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(axis, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        ang = np.linspace(0, 2 * np.pi, segments + 1)
        ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2  # [S+1, 3]
        bottom = base + radius * ring
        top = base + height * axis + rt * ring
        tile = self._tile[mat]
        offset = self._rng.uniform(0, 4 * tile, size=3)
        arc = 0.0
        for k in range(segments):
            eu = bottom[k + 1] - bottom[k]
            verts = np.stack([bottom[k], bottom[k + 1], top[k + 1], top[k]])
            tris = np.array([[0, 1, 2], [0, 2, 3]])
            lu = np.linalg.norm(eu)
            du = eu / max(lu, 1e-12)
            origin = bottom[k] - arc * du - offset
            self._push(verts, tris, cls, mat, tint, origin, du / tile, axis / tile)
            arc += lu
        if caps:
            for centre, rim, flip in ((base, bottom, True), (base + height * axis, top, False)):
                verts = np.concatenate([centre[None], rim[:-1]])
                idx = np.arange(segments)
                tris = np.stack([np.zeros(segments, int), 1 + idx, 1 + (idx + 1) % segments], axis=1)
                if flip:
                    tris = tris[:, [0, 2, 1]]
                self._push(verts, tris, cls, mat, tint, centre - offset, e1 / tile, e2 / tile)

    def ellipsoid(self, center, radii, cls: int, mat: int, tint=(1.0, 1.0, 1.0), R: np.ndarray | None = None, *, rings: int = 6, segments: int = 10) -> None:
        """Low-polygon ellipsoid of radii [3] around center [3] (cushions, bowls, foliage)."""
        c = np.asarray(center, dtype=np.float64)
        r = np.asarray(radii, dtype=np.float64)
        R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
        th = np.linspace(0, np.pi, rings + 1)
        ph = np.linspace(0, 2 * np.pi, segments + 1)[:-1]
        pts = np.stack(np.meshgrid(th, ph, indexing="ij"), -1).reshape(-1, 2)
        unit = np.stack([np.sin(pts[:, 0]) * np.cos(pts[:, 1]), np.sin(pts[:, 0]) * np.sin(pts[:, 1]), np.cos(pts[:, 0])], 1)
        verts = c + (unit * r) @ R.T
        tris = []
        for i in range(rings):
            for j in range(segments):
                a = i * segments + j
                b = i * segments + (j + 1) % segments
                tris.append([a, a + segments, b + segments])
                tris.append([a, b + segments, b])
        tris = np.array(tris)
        tile = self._tile[mat]
        origin = c - self._rng.uniform(0, 4 * tile, size=3)
        self._push(verts, tris, cls, mat, tint, origin, R[:, 0] / tile, R[:, 2] / tile)

    def sheet(self, p0, eu, ev, depth_amp: float, folds: float, cls: int, mat: int, tint=(1.0, 1.0, 1.0), *, columns: int = 24, phase: float = 0.0) -> None:
        """A hanging cloth: the parallelogram (p0, eu, ev) waved along its normal (curtains)."""
        p0, eu, ev = (np.asarray(a, dtype=np.float64) for a in (p0, eu, ev))
        n = np.cross(eu, ev)
        n /= np.linalg.norm(n)
        s = np.linspace(0.0, 1.0, columns + 1)
        wave = depth_amp * np.sin(2 * np.pi * folds * s + phase)
        top = p0 + s[:, None] * eu + wave[:, None] * n
        bottom = top + ev
        verts = np.concatenate([top, bottom])
        k = np.arange(columns)
        m = columns + 1
        tris = np.concatenate([np.stack([k, k + 1, k + 1 + m], 1), np.stack([k, k + 1 + m, k + m], 1)])
        tile = self._tile[mat]
        du = eu / np.linalg.norm(eu)
        dv = ev / np.linalg.norm(ev)
        origin = p0 - self._rng.uniform(0, 4 * tile, size=3)
        self._push(verts, tris, cls, mat, tint, origin, dv / tile, du / tile)

    def finish(self) -> MeshArrays:
        cols = list(zip(*self._attrs))
        return MeshArrays(
            vertices=np.concatenate(self._verts),
            triangles=np.concatenate(self._tris),
            face_class=np.concatenate(cols[0]).astype(np.int64),
            face_material=np.concatenate(cols[1]).astype(np.int64),
            face_tint=np.concatenate(cols[2]).astype(np.float32),
            face_origin=np.concatenate(cols[3]).astype(np.float32),
            face_axis_u=np.concatenate(cols[4]).astype(np.float32),
            face_axis_v=np.concatenate(cols[5]).astype(np.float32),
            face_object=np.concatenate(cols[6]).astype(np.int64),
        )
