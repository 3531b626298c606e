"""Analytic ray intersection with the shapes a room is built from: boxes, cylinders, spheres.

Every primitive has a rigid local frame (``rotation`` [3, 3] whose columns are the local axes
in world coordinates, ``center`` [3]) and answers two questions for a batch of rays:

- ``entry_t(o, d)``: the ray parameter ``t`` [M] where the ray enters it (``inf`` on a miss);
  rays are ``o + t d`` and ``d`` need not be unit length. A box seen from inside (the room)
  answers with the exit instead, since that is the wall the camera sees.
- ``surface(p)``: for points ``p`` [M, 3] on its surface, the outward normal [M, 3], the face
  index [M] (which selects a texture) and surface coordinates ``uv`` [M, 2] in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EPS = 1e-6


def rotation_y(angle: float) -> np.ndarray:
    """[3, 3] rotation about the y (vertical, pointing down) axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Primitive:
    """Base: a rigid frame and one texture index per face."""

    center: np.ndarray
    rotation: np.ndarray
    textures: tuple  # texture index per face

    def to_local(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rays [M, 3] to local rays (row vectors times R = R^T applied to columns)."""
        return (o - self.center) @ self.rotation, d @ self.rotation

    def points_to_local(self, p: np.ndarray) -> np.ndarray:
        return (p - self.center) @ self.rotation

    def normals_to_world(self, n: np.ndarray) -> np.ndarray:
        return n @ self.rotation.T

    def bounding_radius(self) -> float:
        raise NotImplementedError

    def contains(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """[M] bool: points [M, 3] inside the primitive grown by ``margin``."""
        raise NotImplementedError


@dataclass
class Box(Primitive):
    """An oriented box with half extents ``half`` [3]; ``inside=True`` for the room itself."""

    half: np.ndarray = None
    inside: bool = False

    def _slabs(self, o, d):
        ol, dl = self.to_local(o, d)
        tmin = np.full(len(o), -np.inf)
        tmax = np.full(len(o), np.inf)
        # Per axis on columns: numpy reductions over a length-3 axis are several times slower.
        for k in range(3):
            dk = dl[:, k]
            inv = 1.0 / np.where(np.abs(dk) < 1e-12, 1e-12, dk)
            t1 = (-self.half[k] - ol[:, k]) * inv
            t2 = (self.half[k] - ol[:, k]) * inv
            np.maximum(tmin, np.minimum(t1, t2), out=tmin)
            np.minimum(tmax, np.maximum(t1, t2), out=tmax)
        return tmin, tmax

    def entry_t(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        tmin, tmax = self._slabs(o, d)
        hit = tmin <= tmax
        t = tmax if self.inside else tmin
        return np.where(hit & (t > EPS), t, np.inf)

    def surface(self, p: np.ndarray):
        pl = self.points_to_local(p)
        rel = np.abs(pl) / self.half
        axis = np.argmax(rel, axis=1)
        sign = np.sign(pl[np.arange(len(pl)), axis])
        sign[sign == 0] = 1.0
        n = np.zeros_like(pl)
        n[np.arange(len(pl)), axis] = sign
        if self.inside:
            n = -n
        face = axis * 2 + (sign > 0)
        # Surface coordinates: the two other local axes, offset per face so faces differ.
        others = np.array([[2, 1], [0, 2], [0, 1]])[axis]
        uv = np.stack(
            [pl[np.arange(len(pl)), others[:, 0]], pl[np.arange(len(pl)), others[:, 1]]], axis=1
        )
        uv = uv + face[:, None] * 3.7
        return self.normals_to_world(n), face, uv

    def bounding_radius(self) -> float:
        return float(np.linalg.norm(self.half))

    def contains(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        pl = np.abs(self.points_to_local(p))
        return (pl <= self.half + margin).all(axis=1)


@dataclass
class Cylinder(Primitive):
    """A capped cylinder along the local y axis: ``radius``, ``half_height``."""

    radius: float = 0.3
    half_height: float = 0.5

    def entry_t(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        ol, dl = self.to_local(o, d)
        r, hh = self.radius, self.half_height
        a = dl[:, 0] ** 2 + dl[:, 2] ** 2
        b = 2 * (ol[:, 0] * dl[:, 0] + ol[:, 2] * dl[:, 2])
        c = ol[:, 0] ** 2 + ol[:, 2] ** 2 - r * r
        disc = b * b - 4 * a * c
        ok = (disc >= 0) & (a > 1e-12)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = (-b - sq) / (2 * np.where(a > 1e-12, a, 1.0))
        ys = ol[:, 1] + ts * dl[:, 1]
        t_side = np.where(ok & (np.abs(ys) <= hh) & (ts > EPS), ts, np.inf)
        t_cap = np.full(len(o), np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for y0 in (-hh, hh):
                tc = (y0 - ol[:, 1]) / np.where(np.abs(dl[:, 1]) < 1e-12, 1e-12, dl[:, 1])
                xc = ol[:, 0] + tc * dl[:, 0]
                zc = ol[:, 2] + tc * dl[:, 2]
                good = (tc > EPS) & (xc * xc + zc * zc <= r * r)
                t_cap = np.where(good & (tc < t_cap), tc, t_cap)
        return np.minimum(t_side, t_cap)

    def surface(self, p: np.ndarray):
        pl = self.points_to_local(p)
        rad = np.hypot(pl[:, 0], pl[:, 2])
        cap = np.abs(np.abs(pl[:, 1]) - self.half_height) < np.abs(rad - self.radius)
        n = np.zeros_like(pl)
        safe = np.maximum(rad, 1e-12)
        n[:, 0] = np.where(cap, 0.0, pl[:, 0] / safe)
        n[:, 2] = np.where(cap, 0.0, pl[:, 2] / safe)
        n[:, 1] = np.where(cap, np.sign(pl[:, 1]), 0.0)
        face = np.where(cap, 1 + (pl[:, 1] > 0), 0).astype(np.int64)
        ang = np.arctan2(pl[:, 2], pl[:, 0])
        uv = np.where(
            cap[:, None],
            np.stack([pl[:, 0], pl[:, 2]], axis=1) + 5.0,
            np.stack([ang * self.radius, pl[:, 1]], axis=1),
        )
        return self.normals_to_world(n), face, uv

    def bounding_radius(self) -> float:
        return float(np.hypot(self.radius, self.half_height))

    def contains(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        pl = self.points_to_local(p)
        return (np.hypot(pl[:, 0], pl[:, 2]) <= self.radius + margin) & (
            np.abs(pl[:, 1]) <= self.half_height + margin
        )


@dataclass
class Sphere(Primitive):
    radius: float = 0.3

    def entry_t(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        oc = o - self.center
        a = np.einsum("ij,ij->i", d, d)
        b = 2 * np.einsum("ij,ij->i", oc, d)
        c = np.einsum("ij,ij->i", oc, oc) - self.radius**2
        disc = b * b - 4 * a * c
        ok = disc >= 0
        t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / (2 * a)
        return np.where(ok & (t > EPS), t, np.inf)

    def surface(self, p: np.ndarray):
        pl = self.points_to_local(p)
        n = pl / self.radius
        lon = np.arctan2(n[:, 2], n[:, 0])
        lat = np.arcsin(np.clip(n[:, 1], -1, 1))
        uv = np.stack([lon * self.radius, lat * self.radius], axis=1)
        return self.normals_to_world(n), np.zeros(len(p), dtype=np.int64), uv

    def bounding_radius(self) -> float:
        return float(self.radius)

    def contains(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return np.linalg.norm(p - self.center, axis=1) <= self.radius + margin
