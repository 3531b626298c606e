"""Source views: what a user has, turned into a list of ``(camera, photo or None)``.

Every reader returns a :class:`Views`: the views in the order their source gives them, what
produced them, and one-line notes for the report. ``docs/views.md`` describes each source:

- :func:`load_cameras`: a trained scene's cameras, INRIA ``cameras.json``
  (:mod:`~phgs_cli.views.inria`) or COLMAP's text model (:mod:`~phgs_cli.views.colmap`);
- :func:`spread_subset`: a few of hundreds, spread out (:mod:`~phgs_cli.views.subset`);
- :func:`attach_images`: their photos from a folder, by name (:mod:`~phgs_cli.views.images`);
- :func:`views_from_args`, :func:`load_views_file`: repeated ``--image``/``--camera``, or a
  views file (:mod:`~phgs_cli.views.pairs`);
- :func:`derive_views`: cameras derived from the Gaussians when there is none
  (:mod:`~phgs_cli.views.derived`).
"""

from __future__ import annotations

from pathlib import Path

from phgs_cli.errors import CameraError, UsageError
from phgs_cli.views.base import SourceView, Views, camera_centre, look_at
from phgs_cli.views.colmap import find_colmap_text, load_colmap_text
from phgs_cli.views.derived import GridFit, derive_views, detect_grid
from phgs_cli.views.images import attach_images
from phgs_cli.views.inria import load_inria_cameras
from phgs_cli.views.pairs import load_views_file, pair_args, views_from_args
from phgs_cli.views.subset import DEFAULT_MAX_VIEWS, spread_indices, spread_subset

__all__ = [
    "DEFAULT_MAX_VIEWS",
    "GridFit",
    "SourceView",
    "Views",
    "attach_images",
    "camera_centre",
    "derive_views",
    "detect_grid",
    "find_colmap_text",
    "load_cameras",
    "load_colmap_text",
    "load_inria_cameras",
    "load_views_file",
    "look_at",
    "pair_args",
    "spread_indices",
    "spread_subset",
    "views_from_args",
]


def load_cameras(path: str | Path) -> Views:
    """A trained scene's cameras (``--cameras``), whichever format ``path`` holds.

    - a ``.json`` file: INRIA ``cameras.json``;
    - ``cameras.txt`` or ``images.txt``, or a folder holding both (or ``sparse/0`` with
      them): COLMAP's text model;
    - a folder holding ``cameras.json`` (the trainer's output folder): that file.

    Raises:
        UsageError: nothing at ``path`` (exit 2, as for every file the user names).
        CameraError: nothing readable there, or the file is malformed.
    """
    path = Path(path)
    if not path.exists():
        raise UsageError("--cameras: no such file or folder", path)
    if path.is_file() and path.suffix.lower() == ".json":
        return load_inria_cameras(path)
    if path.is_dir() and (path / "cameras.json").is_file():
        return load_inria_cameras(path / "cameras.json")
    if find_colmap_text(path) is not None:
        return load_colmap_text(path)
    raise CameraError(
        "not a cameras file: expected an INRIA cameras.json, or COLMAP's cameras.txt + "
        "images.txt (a file of them or their folder)",
        path,
    )
