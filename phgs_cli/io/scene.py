"""Scene folders: the reference views that ``phgs eval`` and training compare renders with.

A scene folder (the layout ``phgs synth`` writes, and the one a user's own data can follow)::

    source.png, camera.json        the source view the backbone saw
    targets/NN.png, targets/NN.json  target views and their cameras (world = the .ply's frame)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phgs_cli.errors import PhgsError
from phgs_cli.io.camera import Camera, load_camera
from phgs_cli.io.image import load_image


@dataclass
class View:
    """A reference view: its name, camera and [H, W, 3] image in ``[0, 1]``."""

    name: str
    camera: Camera
    image: np.ndarray


def load_targets(scene_dir: str | Path) -> list[View]:
    """The target views of a scene folder, sorted by name.

    Raises:
        PhgsError: no ``targets/`` folder, no views in it, or an image without a camera.
    """
    tdir = Path(scene_dir) / "targets"
    if not tdir.is_dir():
        raise PhgsError("no targets/ folder (expected targets/NN.png + targets/NN.json)", scene_dir)
    views = []
    for img_path in sorted(tdir.glob("*.png")) + sorted(tdir.glob("*.jpg")):
        cam_path = img_path.with_suffix(".json")
        if not cam_path.exists():
            raise PhgsError(f"target image {img_path.name} has no camera {cam_path.name}", tdir)
        img = load_image(img_path).astype(np.float64)
        cam = load_camera(cam_path).scaled_to(img.shape[1], img.shape[0], str(cam_path))
        views.append(View(img_path.stem, cam, img))
    if not views:
        raise PhgsError("targets/ holds no .png or .jpg views", tdir)
    return views


def load_source(scene_dir: str | Path) -> View:
    """The source view (``source.png`` + ``camera.json``) of a scene folder."""
    d = Path(scene_dir)
    img = load_image(d / "source.png").astype(np.float64)
    cam = load_camera(d / "camera.json").scaled_to(img.shape[1], img.shape[0])
    return View("source", cam, img)


def scenes_of(path: str | Path) -> list[Path]:
    """Scene folders named by ``path``: a scene folder itself, or a ``manifest.json``.

    A manifest is a JSON object whose ``scenes`` list holds folders relative to it (what
    ``phgs synth`` writes).

    Raises:
        PhgsError: neither a scene folder nor a readable manifest with a ``scenes`` list.
    """
    p = Path(path)
    if p.is_dir():
        if (p / "targets").is_dir():
            return [p]
        if (p / "manifest.json").exists():
            p = p / "manifest.json"
        else:
            raise PhgsError(
                "neither a scene folder (no targets/) nor a folder with manifest.json", p
            )
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise PhgsError("no such scene folder or manifest", p) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PhgsError(f"cannot read manifest: {exc}", p) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("scenes"), list) or not doc["scenes"]:
        raise PhgsError("manifest must be a JSON object with a non-empty 'scenes' list", p)
    return [p.parent / str(s) for s in doc["scenes"]]
