"""Random RealEstate10K-like interiors: a room, furniture, wall insets, lights.

The world frame is the source camera's OpenCV frame (x right, y down, z forward), so the
simulated backbone's output needs no transform and the source camera is the identity. The
room itself is laid out in a "room frame" (y down, floor at ``y = camera height``) and turned
into the camera frame by a yaw, a pitch and a small roll, the way a hand-held or robot-mounted
camera looks into a room.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from phgs_cli.synth.primitives import (
    Box,
    Cylinder,
    Primitive,
    Sphere,
    rotation_x,
    rotation_y,
    rotation_z,
)
from phgs_cli.synth.textures import Texture, random_texture


@dataclass
class Lighting:
    """Ambient + point light (``point`` [3] world position) + directional light."""

    ambient: float
    point: np.ndarray
    point_power: float
    direction: np.ndarray  # [3] unit, the direction light travels
    direction_power: float
    tint: tuple = (1.0, 1.0, 1.0)


@dataclass
class Scene:
    """Primitives (index 0 is the room), the textures they reference, and the lighting."""

    primitives: list[Primitive]
    textures: list[Texture]
    lighting: Lighting
    background: tuple = (0.0, 0.0, 0.0)
    room_to_camera: np.ndarray = field(default_factory=lambda: np.eye(3))
    info: dict = field(default_factory=dict)

    @property
    def room(self) -> Box:
        return self.primitives[0]

    def free_space(self, points: np.ndarray, margin: float = 0.25) -> np.ndarray:
        """[M] bool: points [M, 3] inside the room by ``margin`` and outside every object."""
        room = self.room
        ok = (np.abs(room.points_to_local(points)) <= room.half - margin).all(axis=1)
        for p in self.primitives[1:]:
            ok &= ~p.contains(points, margin)
        return ok


@dataclass(frozen=True)
class RoomRanges:
    """The ranges a room, its furniture, textures and lights are drawn from.

    Sizes are in metres; counts are ``[low, high)`` of ``rng.integers``; ``texture_scale``
    multiplies every texture's pattern size, drawn once per room. Each range takes one draw
    from the stream whatever its bounds, but ``texture_scale`` at (1, 1), the presets', takes
    none: the presets' rooms draw the numbers a room without the factor draws.
    """

    width: tuple[float, float] = (3.0, 6.5)
    depth: tuple[float, float] = (3.5, 8.0)
    height: tuple[float, float] = (2.4, 3.1)
    furniture: tuple[int, int] = (1, 4)
    tables: tuple[int, int] = (1, 4)
    cylinders: tuple[int, int] = (0, 4)
    spheres: tuple[int, int] = (0, 3)
    insets: tuple[int, int] = (1, 5)
    ambient: tuple[float, float] = (0.3, 0.5)
    point_power: tuple[float, float] = (0.5, 1.0)
    direction_power: tuple[float, float] = (0.1, 0.35)
    warmth: float = 0.08
    texture_scale: tuple[float, float] = (1.0, 1.0)


# The rooms of phgs synth's presets (RealEstate10K-like living rooms).
ROOM_PRESET = RoomRanges()
# Wider: from a box room to a hall, cluttered or bare, dim or bright, tinted light, patterns
# from fine to coarse (the refiner's training data of ``phgs synth --family wide``).
ROOM_WIDE = RoomRanges(
    width=(2.2, 11.0),
    depth=(2.5, 13.0),
    height=(2.2, 4.5),
    furniture=(0, 7),
    tables=(0, 6),
    cylinders=(0, 7),
    spheres=(0, 5),
    insets=(0, 8),
    ambient=(0.08, 0.75),
    point_power=(0.15, 1.8),
    direction_power=(0.0, 0.8),
    warmth=0.25,
    texture_scale=(0.35, 2.5),
)


class _Builder:
    def __init__(self, rng: np.random.Generator, rot: np.ndarray, texture_scale: float = 1.0):
        self.rng = rng
        self.rot = rot  # room frame -> camera frame
        self.texture_scale = texture_scale
        self.prims: list[Primitive] = []
        self.textures: list[Texture] = []

    def tex(self, role: str, kinds: tuple | None = None) -> int:
        t = random_texture(self.rng, role, kinds)
        if self.texture_scale != 1.0:
            t = replace(t, scale=t.scale * self.texture_scale)
        self.textures.append(t)
        return len(self.textures) - 1

    def add(self, cls, center_room, yaw: float = 0.0, **kw) -> Primitive:
        c = self.rot @ np.asarray(center_room, dtype=np.float64)
        r = self.rot @ rotation_y(yaw)
        p = cls(center=c, rotation=r, **kw)
        self.prims.append(p)
        return p


def random_scene(rng: np.random.Generator, ranges: RoomRanges = ROOM_PRESET) -> Scene:
    """A random furnished room seen from a camera inside it.

    Args:
        rng: the generator; the same state gives the same scene.
        ranges: what the room is drawn from (the presets' rooms by default).
    """
    width = rng.uniform(*ranges.width)
    depth = rng.uniform(*ranges.depth)
    height = rng.uniform(*ranges.height)
    cam_h = rng.uniform(1.1, 1.7)  # camera height above the floor
    back = rng.uniform(0.4, 1.4)  # floor distance from the camera to the wall behind it
    off_x = rng.uniform(-0.3, 0.3) * width
    yaw = rng.uniform(-0.45, 0.45)
    pitch = -rng.uniform(0.0, 0.3)  # looking level or slightly down (x-rotation sign)
    roll = rng.normal(0.0, 0.015)
    rot = rotation_z(roll) @ rotation_x(pitch) @ rotation_y(yaw)

    # Drawn only for ranges that have one, so the presets' rooms keep their seeds.
    tex_scale = 1.0 if ranges.texture_scale == (1.0, 1.0) else rng.uniform(*ranges.texture_scale)
    b = _Builder(rng, rot, float(tex_scale))
    x0, x1 = -width / 2 - off_x, width / 2 - off_x
    z0, z1 = -back, depth - back
    y_floor, y_ceil = cam_h, cam_h - height
    wall_tex = b.tex("wall")
    accent = b.tex("wall") if rng.uniform() < 0.5 else wall_tex
    floor_tex, ceil_tex = b.tex("floor"), b.tex("ceiling")
    # Box faces: 0/1 = -x/+x walls, 2/3 = ceiling (-y) / floor (+y), 4/5 = back/front walls.
    b.add(
        Box,
        [(x0 + x1) / 2, (y_floor + y_ceil) / 2, (z0 + z1) / 2],
        half=np.array([(x1 - x0) / 2, height / 2, (z1 - z0) / 2]),
        inside=True,
        textures=(wall_tex, accent, ceil_tex, floor_tex, wall_tex, accent),
    )

    def in_view(p_room: np.ndarray, margin: float = 0.0) -> bool:
        p = rot @ p_room
        if p[2] < 0.8:
            return False
        u, v = p[0] / p[2], p[1] / p[2]
        return abs(u) < 0.75 + margin and abs(v) < 0.55 + margin

    placed: list[tuple[float, float, float]] = []  # (x, z, radius) footprints on the floor

    def free_spot(radius: float, tries: int = 40, wall: bool = False):
        for _ in range(tries):
            # An object too large for the room along a wall has no spot there: try again
            # (another wall, or give up) rather than draw from an empty interval.
            if wall:  # against the far wall or a side wall
                side = rng.integers(0, 3)
                if side == 0:
                    if x1 - x0 < 2 * radius:
                        continue
                    x, z = rng.uniform(x0 + radius, x1 - radius), z1 - radius - 0.02
                else:
                    if z1 - radius < z0 + 1.5:
                        continue
                    x = x0 + radius + 0.02 if side == 1 else x1 - radius - 0.02
                    z = rng.uniform(z0 + 1.5, z1 - radius)
            else:
                if x1 - x0 < 2 * radius + 0.1 or z1 - 0.95 < 2 * radius:
                    return None
                x = rng.uniform(x0 + radius + 0.05, x1 - radius - 0.05)
                z = rng.uniform(0.9 + radius, z1 - radius - 0.05)
            if np.hypot(x, z) < radius + 1.0:  # keep clear of the camera and its motion
                continue
            if not in_view(np.array([x, y_floor - 0.3, z]), 0.25):
                continue
            if any(np.hypot(x - px, z - pz) < radius + pr for px, pz, pr in placed):
                continue
            placed.append((x, z, radius))
            return x, z
        return None

    tops: list[tuple[float, float, float, float]] = []  # (x, z, y_top, radius) for props

    # Large furniture against the walls: cabinets, shelves, sofas.
    for _ in range(rng.integers(*ranges.furniture)):
        sx, sy, sz = rng.uniform(0.6, 1.8), rng.uniform(0.4, 1.9), rng.uniform(0.3, 0.7)
        spot = free_spot(float(np.hypot(sx, sz) / 2), wall=True)
        if spot is None:
            continue
        x, z = spot
        face_yaw = 0.0 if abs(z - (z1 - np.hypot(sx, sz) / 2 - 0.02)) < 1e-6 else np.pi / 2
        t_main = b.tex("furniture")
        t_front = (
            b.tex("furniture", ("text", "stripes", "wood", "checker"))
            if rng.uniform() < 0.5
            else t_main
        )
        b.add(
            Box,
            [x, y_floor - sy / 2, z],
            yaw=face_yaw + rng.normal(0, 0.03),
            half=np.array([sx / 2, sy / 2, sz / 2]),
            textures=(t_main, t_main, t_main, t_main, t_front, t_front),
        )
        tops.append((x, z, y_floor - sy, min(sx, sz) / 2))

    # Free-standing tables (a top on four legs) and boxes.
    for _ in range(rng.integers(*ranges.tables)):
        sx, sz = rng.uniform(0.5, 1.4), rng.uniform(0.4, 1.0)
        spot = free_spot(float(np.hypot(sx, sz) / 2))
        if spot is None:
            continue
        x, z = spot
        yaw_t = rng.uniform(-np.pi, np.pi)
        t_top = b.tex("furniture")
        if rng.uniform() < 0.55:  # table
            th, ht = rng.uniform(0.03, 0.07), rng.uniform(0.45, 0.85)
            b.add(
                Box,
                [x, y_floor - ht + th / 2, z],
                yaw=yaw_t,
                half=np.array([sx / 2, th / 2, sz / 2]),
                textures=(t_top,),
            )
            leg_tex, lw = b.tex("furniture", ("wood", "plaster")), rng.uniform(0.025, 0.05)
            ry = rotation_y(yaw_t)
            for ex in (-1, 1):
                for ez in (-1, 1):
                    off = ry @ np.array([ex * (sx / 2 - lw), 0.0, ez * (sz / 2 - lw)])
                    b.add(
                        Box,
                        [x + off[0], y_floor - (ht - th) / 2, z + off[2]],
                        yaw=yaw_t,
                        half=np.array([lw / 2, (ht - th) / 2, lw / 2]),
                        textures=(leg_tex,),
                    )
            tops.append((x, z, y_floor - ht, min(sx, sz) / 2))
        else:
            sy = rng.uniform(0.3, 1.0)
            b.add(
                Box,
                [x, y_floor - sy / 2, z],
                yaw=yaw_t,
                half=np.array([sx / 2, sy / 2, sz / 2]),
                textures=(t_top,),
            )
            tops.append((x, z, y_floor - sy, min(sx, sz) / 2))

    # Cylinders: columns and bins on the floor, vases and lamps on furniture.
    for _ in range(rng.integers(*ranges.cylinders)):
        r = rng.uniform(0.06, 0.3)
        tex = (b.tex("furniture"), b.tex("furniture", ("plaster", "gradient")))
        if tops and rng.uniform() < 0.6:
            x, z, y_top, rad = tops[rng.integers(len(tops))]
            r = min(r, rad * 0.8)
            h = rng.uniform(0.1, 0.5)
            b.add(
                Cylinder,
                [x, y_top - h / 2, z],
                radius=r,
                half_height=h / 2,
                textures=(tex[0], tex[1], tex[1]),
            )
        else:
            spot = free_spot(r)
            if spot is None:
                continue
            h = rng.uniform(0.3, height * 0.9)
            b.add(
                Cylinder,
                [spot[0], y_floor - h / 2, spot[1]],
                radius=r,
                half_height=h / 2,
                textures=(tex[0], tex[1], tex[1]),
            )

    # Spheres: balls on the floor or on furniture, a pendant lamp.
    for _ in range(rng.integers(*ranges.spheres)):
        r = rng.uniform(0.08, 0.3)
        tex = (b.tex("furniture", ("plaster", "stripes", "checker", "gradient")),)
        if tops and rng.uniform() < 0.5:
            x, z, y_top, rad = tops[rng.integers(len(tops))]
            r = min(r, rad)
            b.add(Sphere, [x, y_top - r, z], radius=r, textures=tex)
        else:
            spot = free_spot(r)
            if spot is None:
                continue
            y = y_floor - r if rng.uniform() < 0.6 else y_ceil + rng.uniform(0.5, 1.0)
            b.add(Sphere, [spot[0], y, spot[1]], radius=r, textures=tex)

    # Wall insets: doors, windows, posters; a rug on the floor. Thin boxes, so they have edges
    # in depth as well as in colour.
    for _ in range(rng.integers(*ranges.insets)):
        kind = rng.choice(["door", "window", "poster", "poster"])
        if kind == "door":
            iw, ih, y_mid = rng.uniform(0.8, 1.0), rng.uniform(1.9, 2.1), None
        elif kind == "window":
            iw, ih, y_mid = rng.uniform(0.7, 1.6), rng.uniform(0.8, 1.4), None
        else:
            iw, ih, y_mid = rng.uniform(0.3, 1.1), rng.uniform(0.3, 0.9), None
        y_bottom = {"door": y_floor, "window": y_floor - rng.uniform(0.8, 1.0)}.get(
            kind, y_floor - rng.uniform(1.0, 1.5)
        )
        y_mid = y_bottom - ih / 2
        if y_mid - ih / 2 < y_ceil + 0.05:
            continue
        th = rng.uniform(0.015, 0.05)
        wall = rng.integers(0, 3)
        tex = b.tex(
            "inset",
            ("plaster", "wood")
            if kind == "door"
            else ("gradient", "plaster")
            if kind == "window"
            else None,
        )
        if wall == 0:
            x = rng.uniform(x0 + iw / 2 + 0.1, x1 - iw / 2 - 0.1)
            center, yaw_i = [x, y_mid, z1 - th / 2], 0.0
        else:
            x = x0 + th / 2 if wall == 1 else x1 - th / 2
            center, yaw_i = (
                [x, y_mid, rng.uniform(max(z0 + iw / 2 + 0.1, 0.5), z1 - iw / 2 - 0.1)],
                np.pi / 2,
            )
        if not in_view(np.asarray(center, dtype=np.float64), 0.3):
            continue
        b.add(Box, center, yaw=yaw_i, half=np.array([iw / 2, ih / 2, th / 2]), textures=(tex,))
    if rng.uniform() < 0.5:
        rw, rd = rng.uniform(1.0, 2.5), rng.uniform(0.8, 2.0)
        x = rng.uniform(x0 + rw / 2, x1 - rw / 2)
        z = rng.uniform(max(z0 + rd / 2, 1.2), max(z1 - rd / 2, 1.3))
        b.add(
            Box,
            [x, y_floor - 0.006, z],
            yaw=rng.uniform(-0.3, 0.3),
            half=np.array([rw / 2, 0.006, rd / 2]),
            textures=(b.tex("inset", ("stripes", "checker", "plaster", "tiles")),),
        )

    light_room = np.array(
        [
            rng.uniform(x0 + 0.5, x1 - 0.5),
            y_ceil + rng.uniform(0.5, 0.9),
            rng.uniform(0.5, max(z1 - 0.5, 0.6)),
        ]
    )
    d_room = np.array([rng.uniform(-1, 1), rng.uniform(0.3, 1.0), rng.uniform(-1, 1)])
    d_room /= np.linalg.norm(d_room)
    warm = rng.uniform(-ranges.warmth, ranges.warmth)
    lighting = Lighting(
        ambient=float(rng.uniform(*ranges.ambient)),
        point=rot @ light_room,
        point_power=float(rng.uniform(*ranges.point_power)),
        direction=rot @ d_room,
        direction_power=float(rng.uniform(*ranges.direction_power)),
        tint=(1.0 + warm, 1.0, 1.0 - warm),
    )
    info = {
        "width": width,
        "depth": depth,
        "height": height,
        "camera_height": cam_h,
        "yaw": yaw,
        "pitch": pitch,
        "roll": roll,
        "primitives": len(b.prims),
    }
    if ranges != ROOM_PRESET:
        info.update(texture_scale=float(tex_scale), ranges=asdict(ranges))
    return Scene(b.prims, b.textures, lighting, room_to_camera=rot, info=info)
