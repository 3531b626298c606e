"""Which source views ``phgs compact`` uses, from what the command line gives (docs/views.md).

:class:`SourceArgs` holds the inputs as given: repeated ``--image``/``--camera``, a views file
(``--views``), a trained scene's cameras (``--cameras``, with ``--images DIR``), or none of
them. :func:`check_source_args` refuses the combinations that make no sense before any file is
read; :func:`resolve_views` turns the rest into :class:`~phgs_cli.views.base.Views`:

1. ``--views FILE``: the views it lists;
2. ``--cameras``: those cameras (at most :data:`~phgs_cli.views.subset.DEFAULT_MAX_VIEWS`,
   spread out), with their photos from ``--images DIR`` where it holds them;
3. ``--image``/``--camera``: paired in order; a lone ``--image`` takes the camera the file
   embeds (SHARP), and a lone ``--camera`` is a source view without photo;
4. nothing: the camera the file embeds, else cameras derived from the Gaussians
   (:func:`~phgs_cli.views.derived.derive_views`), which may be none.

A view without photo is fitted to the dense file's render there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera, camera_from_ply
from phgs_cli.views.base import SourceView, Views
from phgs_cli.views.derived import derive_views
from phgs_cli.views.images import attach_images
from phgs_cli.views.pairs import load_views_file, views_from_args
from phgs_cli.views.subset import DEFAULT_MAX_VIEWS, spread_subset

__all__ = ["SourceArgs", "check_source_args", "resolve_views"]


@dataclass(frozen=True)
class SourceArgs:
    """The source-view inputs of one ``phgs compact`` run, as given.

    Attributes:
        images: the ``--image`` values, in order.
        cameras: the ``--camera`` values, in order.
        views: ``--views FILE``.
        camera_set: ``--cameras``: an INRIA ``cameras.json`` or a COLMAP text model.
        images_dir: ``--images DIR``: the photos of ``camera_set``'s cameras.
        max_views: at most this many of ``camera_set``'s cameras are used.
    """

    images: tuple[Path, ...] = ()
    cameras: tuple[Path, ...] = ()
    views: Path | None = None
    camera_set: Path | None = None
    images_dir: Path | None = None
    max_views: int = DEFAULT_MAX_VIEWS

    @classmethod
    def of(cls, image=None, camera=None, **kw) -> SourceArgs:
        """From one path, a list of paths or None for ``image`` and ``camera``."""

        def paths(v):
            if v is None:
                return ()
            return tuple(Path(p) for p in v) if isinstance(v, (list, tuple)) else (Path(v),)

        return cls(paths(image), paths(camera), **kw)

    @property
    def files(self) -> tuple[Path, ...]:
        """Every file named (for the check that no output overwrites an input)."""
        named = (*self.images, *self.cameras, self.views)
        return tuple(p for p in named if p is not None)


def check_source_args(args: SourceArgs) -> None:
    """Refuse the combinations of source-view inputs that make no sense, and named files that
    are not there, before anything is read.

    Raises:
        UsageError: one line saying what to give instead.
    """
    by_hand = bool(args.images or args.cameras)
    if args.views is not None and by_hand:
        raise UsageError(
            "--views lists the source views: give no --image or --camera with it", args.views
        )
    if args.camera_set is not None and by_hand:
        raise UsageError(
            "--cameras gives the source cameras: give their photos with --images DIR, not "
            "--image or --camera",
            args.camera_set,
        )
    if args.views is not None and args.camera_set is not None:
        raise UsageError("give --views or --cameras, not both", args.views)
    if args.images_dir is not None and args.camera_set is None:
        raise UsageError(
            "--images DIR needs --cameras: it finds each camera's photo by the name the "
            "cameras file gives",
            args.images_dir,
        )
    if args.images_dir is not None and not args.images_dir.is_dir():
        raise UsageError("--images: no such folder", args.images_dir)
    if by_hand:
        from phgs_cli.views.pairs import pair_args

        pair_args(args.images, args.cameras)  # counts that do not pair
        for flag, paths in (("--image", args.images), ("--camera", args.cameras)):
            for p in paths:
                _check_file(flag, p)
    if args.views is not None:
        _check_file("--views", args.views)


def _check_file(flag: str, path: Path) -> None:
    what = {"--image": "image file", "--camera": "camera file", "--views": "file"}[flag]
    if not path.exists():
        raise UsageError(f"{flag}: no such {what}", path)
    if not path.is_file():
        raise UsageError(f"{flag}: not a file", path)
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise UsageError(f"{flag}: cannot read: {exc.strerror or exc}", path) from None


def resolve_views(args: SourceArgs, gs: GaussianSet, ply_path: str | Path) -> Views:
    """The source views of one run (module doc), cameras at their own size.

    Raises:
        UsageError: a lone ``--image`` on a file that embeds no camera, and the usage errors
            of the readers (docs/views.md).
        CameraError: a camera that is there but malformed.
    """
    from phgs_cli.views import load_cameras

    check_source_args(args)
    if args.views is not None:
        return spread_subset(load_views_file(args.views), args.max_views)
    if args.camera_set is not None:
        views = spread_subset(load_cameras(args.camera_set), args.max_views)
        return views if args.images_dir is None else attach_images(views, args.images_dir)
    embedded = _embedded(gs, ply_path)
    if args.images or args.cameras:

        def lone_image_camera(img: Path) -> Camera:
            if embedded is None:
                raise UsageError("the file embeds no camera: pass --camera CAM.json", ply_path)
            return embedded

        views = views_from_args(args.images, args.cameras, lone_image_camera)
        if len(views) == 1 and not args.cameras:
            v = views[0]
            views = Views([SourceView(v.camera, v.image, f"{v.origin}, camera embedded")], "args")
        return views
    if embedded is not None:
        note = "the camera the file embeds"
        return Views([SourceView(embedded, None, "embedded camera")], "embedded", (note,))
    return derive_views(gs.means)


def _embedded(gs: GaussianSet, ply_path) -> Camera | None:
    return camera_from_ply(gs.header, str(ply_path)) if gs.header is not None else None
