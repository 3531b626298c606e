"""Photos for cameras from a folder (``--images DIR``), found by the names the camera file gives.

A view's ``name`` (INRIA ``img_name``, usually without extension; COLMAP ``NAME``, with one and
perhaps a sub-folder) finds its photo by the first rule that gives exactly one file:

1. ``DIR/name`` is an image file (COLMAP's names, sub-folders included);
2. an image file in ``DIR`` is named ``name`` plus an image extension (INRIA's names);
3. the same, ignoring case;
4. an image file in ``DIR`` whose name up to its first dot is ``name`` (the INRIA trainer
   cuts COLMAP image names at the first dot, so ``a.b.jpg`` is written ``a``);
5. rules 1-4 on the last part of a name with sub-folders.

A name with an image extension also tries rules 2-4 without it (``a.jpg`` finds ``a.png``, the
photo saved in another format). A rule that finds two files (``a.png`` and ``a.jpg``) decides
nothing; with no rule left the view keeps no photo and the fit matches the dense set's render
there. Files are only listed, never decoded, so a folder of hundreds of photos costs nothing
until a view is fitted.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace
from itertools import islice
from pathlib import Path

from phgs_cli.errors import UsageError
from phgs_cli.views.base import SourceView, Views

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp", ".exr")
# A folder listing of this many entries is a data set root, not a folder of one capture's
# photos; listing further would only cost time.
MAX_LISTED = 200_000


class _Index:
    def __init__(self, folder: Path):
        self.folder = folder
        self.by_stem: dict[str, list[Path]] = defaultdict(list)
        self.by_lower: dict[str, list[Path]] = defaultdict(list)
        self.by_first: dict[str, list[Path]] = defaultdict(list)
        for p in sorted(islice(folder.iterdir(), MAX_LISTED)):
            if p.suffix.lower() not in IMAGE_SUFFIXES or not p.is_file():
                continue
            self.by_stem[p.stem].append(p)
            self.by_lower[p.stem.lower()].append(p)
            if p.name.split(".")[0]:
                self.by_first[p.name.split(".")[0]].append(p)

    def find(self, name: str) -> tuple[Path | None, bool]:
        """The photo for ``name`` and whether a rule found several files."""
        if not name:
            return None, False
        ambiguous = False
        for key in dict.fromkeys((name, Path(name).name)):
            direct = self.folder / key
            if direct.suffix.lower() in IMAGE_SUFFIXES and direct.is_file():
                return direct, False
            # A name with an image extension also finds the photo saved in another format.
            stems = dict.fromkeys(
                (key, Path(key).stem if direct.suffix.lower() in IMAGE_SUFFIXES else key)
            )
            for stem in stems:
                for found in (
                    self.by_stem.get(stem, []),
                    self.by_lower.get(stem.lower(), []),
                    self.by_first.get(stem, []),
                ):
                    if len(found) == 1:
                        return found[0], False
                    ambiguous |= len(found) > 1
        return None, ambiguous


def attach_images(views: Views, folder: str | Path) -> Views:
    """``views`` with the photos found in ``folder`` by their names (rules above).

    Views whose photo is not found keep ``image=None``; a note counts them and names the
    first few.

    Raises:
        UsageError: ``folder`` is not a folder, or not one view's photo is found there (the
            user asked for photos, and a folder matching none is the wrong one).
    """
    folder = Path(folder)
    if not folder.is_dir():
        what = "no such folder" if not folder.exists() else "not a folder"
        raise UsageError(f"--images: {what}", folder)
    index = _Index(folder)
    out: list[SourceView] = []
    missing: list[str] = []
    ambiguous: list[str] = []
    for v in views:
        path, several = index.find(v.name)
        if path is None:
            (ambiguous if several else missing).append(v.name or v.origin)
        out.append(replace(v, image=path))
    found = len(views) - len(missing) - len(ambiguous)
    if found == 0:
        names = [v.name for v in views if v.name][:3]
        example = f" (such as {', '.join(repr(n) for n in names)})" if names else ""
        raise UsageError(
            f"--images: none of the {len(views)} cameras' image names{example} match an image "
            f"file ({', '.join(IMAGE_SUFFIXES[:3])}, ...) in this folder",
            folder,
        )
    notes = [f"photos: {found} of {len(views)} found in {folder}"]
    cases = (
        (missing, "has no photo there", "have no photo there"),
        (ambiguous, "matches several files", "match several files"),
    )
    for names, one, many in cases:
        if names:
            verb = one if len(names) == 1 else many
            notes.append(
                f"{_count(len(names), 'camera')} {verb} ({_some(names)}): "
                "fitted to the dense render instead"
            )
    return Views(out, views.source, (*views.notes, *notes))


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _some(names: list[str], n: int = 3) -> str:
    shown = ", ".join(repr(s) for s in names[:n])
    return shown + (", ..." if len(names) > n else "")
