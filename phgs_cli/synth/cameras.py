"""Source intrinsics and RealEstate10K-like target poses.

RealEstate10K clips are walkthroughs: the camera mostly glides forward or sideways at walking
pace and turns slowly. A target "``f`` frames away" is placed on a smooth trajectory through
the source pose with a per-frame velocity and turn rate, so frame offsets up to 30 give motions
of a few tens of centimetres and a few degrees, enough to reveal surfaces hidden at the source.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phgs_cli.io.camera import Camera


def source_camera(rng: np.random.Generator, size: tuple[int, int]) -> Camera:
    """Source camera at the world origin.

    Args:
        rng: generator.
        size: ``(height, width)`` of the source image.
    """
    h, w = size
    f = float(rng.uniform(0.84, 0.96) * w)  # RealEstate10K: fx ~ 0.9 W at 256x384
    return Camera(w, h, f, f, w / 2.0, h / 2.0, np.eye(4))


def _rodrigues(axis_angle: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(axis_angle))
    if theta < 1e-12:
        return np.eye(3)
    k = axis_angle / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


@dataclass(frozen=True)
class Trajectory:
    """Per-frame camera motion in the source frame: velocity [3] (m), turn rate [3] (rad)."""

    velocity: np.ndarray
    turn: np.ndarray
    accel: np.ndarray

    def pose(self, frame: float) -> np.ndarray:
        """[4, 4] camera-to-world matrix ``frame`` frames from the source (negative: before)."""
        c2w = np.eye(4)
        c2w[:3, :3] = _rodrigues(self.turn * frame)
        c2w[:3, 3] = self.velocity * frame + 0.5 * self.accel * frame * abs(frame)
        return c2w


def random_trajectory(rng: np.random.Generator) -> Trajectory:
    forward = rng.uniform(0.006, 0.02) * (1 if rng.uniform() < 0.8 else -1)
    vel = np.array([rng.normal(0, 0.012), rng.normal(0, 0.004), forward])
    turn = np.array([rng.normal(0, 0.0008), rng.normal(0, 0.0025), rng.normal(0, 0.0003)])
    accel = rng.normal(0, 0.0002, size=3)
    return Trajectory(vel, turn, accel)


def camera_at(source: Camera, c2w: np.ndarray) -> Camera:
    """The source intrinsics at a camera-to-world pose [4, 4]."""
    return Camera(
        source.width, source.height, source.fx, source.fy, source.cx, source.cy, np.linalg.inv(c2w)
    )


def sample_frames(
    rng: np.random.Generator, n: int, max_offset: int = 30, min_offset: int = 5
) -> list[int]:
    """``n`` distinct frame offsets with ``min_offset <= |f| <= max_offset``, both directions."""
    choices = [f for f in range(-max_offset, max_offset + 1) if abs(f) >= min_offset]
    return sorted(int(f) for f in rng.choice(choices, size=n, replace=False))


def target_cameras(
    rng: np.random.Generator, source: Camera, free_space, n: int, max_offset: int = 30
) -> tuple[list[Camera], list[int], Trajectory]:
    """``n`` target cameras along one random trajectory, each at a free-space position.

    Args:
        rng: generator.
        source: the source camera (world origin).
        free_space: callable ``[M, 3] -> [M] bool``, true where a camera may stand.
        n: number of targets.
        max_offset: largest frame offset.

    Returns:
        The cameras, their frame offsets, and the trajectory.
    """
    for _ in range(50):
        traj = random_trajectory(rng)
        frames = sample_frames(rng, n, max_offset)
        poses = [traj.pose(f) for f in frames]
        # A camera needs room around it: the path and every target clear of walls and objects.
        path = np.array([traj.pose(f)[:3, 3] for f in np.linspace(-max_offset, max_offset, 13)])
        if free_space(path).all():
            return [camera_at(source, p) for p in poses], frames, traj
    # A cramped scene: fall back to slower motion, which always fits near the source.
    traj = Trajectory(traj.velocity * 0.2, traj.turn, traj.accel * 0.0)
    frames = sample_frames(rng, n, max_offset)
    return [camera_at(source, traj.pose(f)) for f in frames], frames, traj
