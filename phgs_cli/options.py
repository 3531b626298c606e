"""How ``phgs compact`` works: :class:`CompactOptions`, made of one option type per stage.

Each default is defined once, here or in the stage's own module (``MergeOptions`` in
:mod:`phgs_cli.reduce.merge_options`, ``FitOptions`` in :mod:`phgs_cli.fit`); the command
line reads its defaults from these types. Every type checks its values when built, so an
options object that exists is one the pipeline can run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from phgs_cli.errors import UsageError
from phgs_cli.fit import FitOptions
from phgs_cli.io.image import DEFAULT_MAX_MEGAPIXELS
from phgs_cli.reduce.merge_options import MergeOptions

__all__ = [
    "METHODS",
    "CompactOptions",
    "Limits",
    "OutputOptions",
    "ReduceOptions",
    "RefinerOptions",
]

METHODS = ("merge", "prune")


@dataclass(frozen=True)
class ReduceOptions:
    """What to keep, and how to get there.

    A run needs exactly one of ``keep``, ``count``, ``max_mb`` (a manifest row's ``keep``
    can give it); :func:`phgs_cli.reduce.sampling.keep_count` checks them.

    Attributes:
        keep: keep ratio r in (0, 1]: floor(r * N) are kept.
        count: keep exactly this many.
        max_mb: keep the most Gaussians whose output file, in ``OutputOptions.format`` (ply
            when None; :func:`~phgs_cli.pipeline.compact_file` sets the format it writes),
            is at most this many MB (10^6 bytes) (:mod:`phgs_cli.io.formats.budget`).
        method: ``merge`` (dropped Gaussians merged into kept neighbours) or ``prune``
            (the paper's importance-sampled deletion).
        score: the prune method's sampling criterion (:func:`phgs_cli.reduce.scores.score_names`).
        seed: the prune method's random seed.
    """

    keep: float | None = None
    count: int | None = None
    max_mb: float | None = None
    method: str = "merge"
    score: str = "im"
    seed: int = 0

    def __post_init__(self):
        from phgs_cli.reduce.scores import score_names

        if self.method not in METHODS:
            raise UsageError(f"unknown method {self.method!r}; choose from {', '.join(METHODS)}")
        if self.score not in score_names():
            names = ", ".join(score_names())
            raise UsageError(f"unknown score {self.score!r}; choose from {names}")


@dataclass(frozen=True)
class RefinerOptions:
    """The learned refiner, and the source view it shares with the fit and the check.

    Attributes:
        steps: refinement steps T; None: the weights' default for the keep ratio
            (:func:`phgs_cli.pipeline.default_refine_steps`), 0: none.
        weights: refiner weights (None: the bundled ones).
        size: refinement, the fit and the check work at the source image downscaled to
            this long side in pixels. The bundled refiner was trained at 384x256, and the
            time and memory of all three grow with the pixels. None or 0: full size.
        eps2d: the rasterizer's 2D dilation (None: 0 for SHARP files, else 0.3).
        check: render the source view of the dense and compacted sets and report PSNR
            (always done after refinement or a fit).
    """

    steps: int | None = None
    weights: str | None = None
    size: int | None = 512
    eps2d: float | None = None
    check: bool = False

    def __post_init__(self):
        if self.steps is not None and self.steps < 0:
            raise UsageError("--refine-steps must be >= 0")
        if self.size is not None and 0 < self.size < 16:
            raise UsageError(
                f"--refine-size must be 0 (full size) or at least 16 pixels, got {self.size}"
            )


@dataclass(frozen=True)
class OutputOptions:
    """What is written.

    Attributes:
        format: the output's format (a :mod:`phgs_cli.io.formats` name); None: from the
            output's extension.
        spz_version: SPZ version to write, 4 (zstd) or 3 (gzip).
        ply_format: ``binary_little_endian``, ``binary_big_endian`` or ``ascii`` for .ply
            output; None: the input's.
        sh_degree: drop SH bands above this degree (None: keep the input's).
        drop_normals: leave ``nx``, ``ny``, ``nz`` out.
    """

    format: str | None = None
    spz_version: int = 4
    ply_format: str | None = None
    sh_degree: int | None = None
    drop_normals: bool = False

    def __post_init__(self):
        if self.sh_degree is not None and self.sh_degree not in (0, 1, 2, 3):
            raise UsageError(f"--sh-degree must be 0, 1, 2 or 3, got {self.sh_degree}")


@dataclass(frozen=True)
class Limits:
    """What input is accepted.

    Attributes:
        max_image_megapixels: refuse source images with more pixels than this (10^6), read
            from the image's header before decoding.
        drop_invalid: drop Gaussians with NaN or Inf parameters instead of refusing the file.
    """

    max_image_megapixels: float = DEFAULT_MAX_MEGAPIXELS
    drop_invalid: bool = False

    def __post_init__(self):
        if not (self.max_image_megapixels > 0):  # NaN too
            raise UsageError(
                f"--max-megapixels must be a positive number, got {self.max_image_megapixels}"
            )


@dataclass(frozen=True)
class CompactOptions:
    """How to compact: one options object per stage, each with its own defaults.

    ``CompactOptions(reduce=ReduceOptions(keep=0.25))`` merges, fits and writes as
    ``phgs compact --keep 0.25`` does.

    Attributes:
        reduce: what to keep and by which method.
        merge: how the merge works (:class:`phgs_cli.reduce.merge_options.MergeOptions`).
        fit: the fit after the reduction (:class:`phgs_cli.fit.FitOptions`;
            ``iterations=0``: none).
        refiner: the learned refiner and the source view it works at.
        output: the output's format and what it keeps.
        limits: what input is accepted.
    """

    reduce: ReduceOptions = field(default_factory=ReduceOptions)
    merge: MergeOptions = field(default_factory=MergeOptions)
    fit: FitOptions = field(default_factory=FitOptions)
    refiner: RefinerOptions = field(default_factory=RefinerOptions)
    output: OutputOptions = field(default_factory=OutputOptions)
    limits: Limits = field(default_factory=Limits)

    def __post_init__(self):
        expected = {
            "reduce": ReduceOptions,
            "merge": MergeOptions,
            "fit": FitOptions,
            "refiner": RefinerOptions,
            "output": OutputOptions,
            "limits": Limits,
        }
        for name, kind in expected.items():
            if not isinstance(getattr(self, name), kind):
                got = type(getattr(self, name)).__name__
                raise UsageError(f"CompactOptions.{name} must be a {kind.__name__}, got {got}")


def replace_field(options, path: str, value):
    """``options`` with the field at the dotted ``path`` set to ``value``
    (``replace_field(opts, "fit.iterations", 10)``); JSON lists become tuples.

    Raises:
        UsageError: a name that is not a field, or a value the field's type refuses.
    """
    from dataclasses import fields, is_dataclass, replace

    head, _, rest = path.partition(".")
    names = [f.name for f in fields(options)]
    if head not in names:
        kind = type(options).__name__
        raise UsageError(f"{kind} has no field {head!r}; choose from {', '.join(names)}")
    if not rest:
        return replace(options, **{head: _tuples(value)})
    part = getattr(options, head)
    if not is_dataclass(part):
        raise UsageError(f"{type(options).__name__}.{head} has no fields (in {path!r})")
    return replace(options, **{head: replace_field(part, rest, value)})


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value
