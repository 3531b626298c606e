"""The one data model for a set of 3D Gaussians.

Activation spaces are the ones 3DGS files store, so values round-trip without conversion:

- ``means`` [N, 3]: centres, in the file's frame (for backbone output: the source camera's
  OpenCV frame, x right, y down, z forward).
- ``quats`` [N, 4]: rotation quaternions, w first, not necessarily normalised.
- ``log_scales`` [N, 3]: natural log of the per-axis standard deviations.
- ``opacity_logits`` [N]: opacity before the sigmoid.
- ``sh_dc`` [N, 3]: degree-0 SH coefficients (colour = 0.2820948 * dc + 0.5).
- ``sh_rest`` [N, K, 3]: higher SH bands, K in {0, 3, 8, 15}, coefficient-major then RGB.
- ``extra``: every other per-vertex property (normals included), by name, untouched.
- ``header``: the source file's header with its other elements and comments, so that
  writing the set back reproduces the input's layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from phgs_cli.errors import InvalidGaussiansError

SH_C0 = 0.28209479177387814
SH_REST_COUNTS = {0: 0, 1: 3, 2: 8, 3: 15}


def rotmat_entries(w, x, y, z) -> tuple:
    """The 9 entries, row by row, of the rotation matrix of the unit quaternion ``w, x, y, z``.

    Only arithmetic operators, so the one formula serves numpy arrays, torch tensors (the
    rasterizer's reference twin) and numba scalars (its projection kernels).
    """
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def quat_to_rotmat(quats: np.ndarray) -> np.ndarray:
    """[N, 4] w-first quaternions (any norm) -> [N, 3, 3] float64 rotation matrices."""
    q = np.asarray(quats, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    # The formula's dozens of array operations run on contiguous components, each entry
    # written into its own row: on a strided column each costs more than the whole copy.
    w, x, y, z = np.ascontiguousarray(q.T)
    r = np.empty((9, len(q)))
    for i, entry in enumerate(rotmat_entries(w, x, y, z)):
        r[i] = entry
    return r.T.reshape(-1, 3, 3)


def sigmoid(x: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-x))


# The largest log-scale whose scale, exp(log-scale), is a finite float32: every renderer and
# the fit work in float32, so a larger one is an infinite Gaussian however it is stored.
def _max_log_scale() -> float:
    x = np.float32(np.log(np.finfo(np.float32).max))  # rounds up, to a value exp overflows
    with np.errstate(over="ignore"):
        while not np.isfinite(np.exp(x)):
            x = np.nextafter(x, np.float32(0))
    return float(x)


MAX_LOG_SCALE = _max_log_scale()


def logit(p: np.ndarray) -> np.ndarray:
    """The opacity logit of ``p``, clipped to [1e-7, 1 - 1e-7] so that it stays finite."""
    p = np.clip(p, 1e-7, 1.0 - 1e-7)
    return np.log(p / (1.0 - p))


@dataclass
class GaussianSet:
    """A set of N Gaussians plus what is needed to write them back in their file's layout."""

    means: np.ndarray
    quats: np.ndarray
    log_scales: np.ndarray
    opacity_logits: np.ndarray
    sh_dc: np.ndarray
    sh_rest: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    header: object = None  # phgs_cli.io.ply.header.PlyHeader of the source file, or None
    layout: str = "inria"  # "inria" or "sharp"

    def __post_init__(self):
        n = len(self.means)
        shapes = {
            "means": (self.means, (n, 3)),
            "quats": (self.quats, (n, 4)),
            "log_scales": (self.log_scales, (n, 3)),
            "opacity_logits": (self.opacity_logits, (n,)),
            "sh_dc": (self.sh_dc, (n, 3)),
        }
        for name, (arr, shape) in shapes.items():
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
        if self.sh_rest.ndim != 3 or self.sh_rest.shape[0] != n or self.sh_rest.shape[2] != 3:
            raise ValueError(f"sh_rest has shape {self.sh_rest.shape}, expected [{n}, K, 3]")
        if self.sh_rest.shape[1] not in SH_REST_COUNTS.values():
            raise ValueError(f"sh_rest has K={self.sh_rest.shape[1]}, expected 0, 3, 8 or 15")

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        k = self.sh_rest.shape[1]
        return {v: d for d, v in SH_REST_COUNTS.items()}[k]

    @property
    def opacities(self) -> np.ndarray:
        """Opacity after the sigmoid, [N], in the parameters' float type."""
        return sigmoid(self.opacity_logits)

    @property
    def scales(self) -> np.ndarray:
        """Standard deviations after exp, [N, 3], in the parameters' float type."""
        with np.errstate(over="ignore"):
            return np.exp(self.log_scales)

    @property
    def stored_floats(self) -> int:
        """C: stored floats per Gaussian as the paper counts them (normals excluded)."""
        return 14 + 3 * self.sh_rest.shape[1]

    def float32_bytes(self, n: int | None = None) -> int:
        """Storage as the paper counts it: ``n * C * 4`` bytes."""
        return (len(self) if n is None else n) * self.stored_floats * 4

    def param_arrays(self) -> dict[str, np.ndarray]:
        return {
            "means": self.means,
            "quats": self.quats,
            "log_scales": self.log_scales,
            "opacity_logits": self.opacity_logits,
            "sh_dc": self.sh_dc,
            "sh_rest": self.sh_rest,
        }

    def invalid_mask(self) -> np.ndarray:
        """[N] bool: rows with a NaN or Inf in any Gaussian parameter, or a scale that is
        infinite in float32 (a log-scale above :data:`MAX_LOG_SCALE`)."""
        bad = np.zeros(len(self), dtype=bool)
        for arr in self.param_arrays().values():
            # A float64 sum of finite float32 values is finite: one fast pass in the usual case
            # (inf - inf in the sum is expected here, not worth a warning line).
            with np.errstate(invalid="ignore", over="ignore"):
                if arr.size == 0 or np.isfinite(arr.sum(dtype=np.float64)):
                    continue
            bad |= ~np.isfinite(arr.reshape(len(self), -1)).all(axis=1)
        return bad | self.overflow_mask()

    def overflow_mask(self) -> np.ndarray:
        """[N] bool: rows with a finite log-scale whose exp overflows float32."""
        ls = self.log_scales
        if ls.size == 0 or ls.max(initial=-np.inf) <= MAX_LOG_SCALE:  # NaN compares False
            return np.zeros(len(self), dtype=bool)
        return ((ls > MAX_LOG_SCALE) & np.isfinite(ls)).any(axis=1)

    def subset(self, index: np.ndarray) -> GaussianSet:
        """The Gaussians at ``index`` (int indices or a bool mask), in that order."""
        index = np.asarray(index)

        def pick(v):
            # np.take copies whole rows; fancy indexing copies element by element.
            return v[index] if index.dtype == bool else np.take(v, index, axis=0)

        return replace(
            self,
            **{k: pick(v) for k, v in self.param_arrays().items()},
            extra={k: pick(v) for k, v in self.extra.items()},
        )

    def with_sh_degree(self, degree: int) -> GaussianSet:
        """Drop SH bands above ``degree`` (never adds bands).

        Raises:
            UsageError: ``degree`` outside 0..3.
        """
        if degree not in SH_REST_COUNTS:
            from phgs_cli.errors import UsageError

            raise UsageError(f"SH degree must be 0, 1, 2 or 3, got {degree}")
        k = SH_REST_COUNTS[degree]
        if k >= self.sh_rest.shape[1]:
            return self
        return replace(self, sh_rest=self.sh_rest[:, :k].copy())

    def without_normals(self) -> GaussianSet:
        return replace(
            self, extra={k: v for k, v in self.extra.items() if k not in ("nx", "ny", "nz")}
        )


def concatenate(sets: list[GaussianSet]) -> GaussianSet:
    """One set holding ``sets`` in order (the same SH degree each); the per-vertex extras
    that every set has are concatenated too, the others dropped."""
    arrays = [g.param_arrays() for g in sets]
    shared = [k for k in sets[0].extra if all(k in g.extra for g in sets)]
    return replace(
        sets[0],
        **{k: np.concatenate([a[k] for a in arrays]) for k in arrays[0]},
        extra={k: np.concatenate([g.extra[k] for g in sets]) for k in shared},
    )


def check_valid(gs: GaussianSet, path: str, drop_invalid: bool) -> tuple[GaussianSet, int]:
    """Refuse (or drop, with ``drop_invalid``) Gaussians with NaN/Inf parameters or a scale
    that overflows float32 (:meth:`GaussianSet.invalid_mask`)."""
    bad = gs.invalid_mask()
    n_bad = int(bad.sum())
    if n_bad == 0:
        return gs, 0
    if not drop_invalid:
        first = int(np.flatnonzero(bad)[0])
        names = [k for k, v in gs.param_arrays().items() if not np.isfinite(v[first]).all()]
        what = "NaN or Inf parameters"
        if gs.overflow_mask().any():
            what = "NaN or Inf parameters or a scale that overflows float32"
            ls = gs.log_scales[first]
            names += [f"scale_{a} = {float(ls[a]):g}" for a in range(3) if ls[a] > MAX_LOG_SCALE]
        raise InvalidGaussiansError(
            f"{n_bad} Gaussians have {what} (first: row {first}, {', '.join(names)}); "
            "pass --drop-invalid to drop them",
            path,
        )
    return gs.subset(~bad), n_bad
