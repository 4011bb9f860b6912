"""The shipped dataset: `reconstructed_path`, the folder of the package data stzjax/data/reconstructed.

The folder is package data (it is in the wheel), so `stzjax calibrate` with no dataset works from any
install, not only from a source checkout. Its files are made by data/make_reconstructed.py.
"""

from __future__ import annotations

import importlib.resources
import pathlib
import tempfile

from .read import SOFTENING_FILE

__all__ = ["RECONSTRUCTED_DIR", "reconstructed_path"]

#: Name of the shipped dataset's folder inside the stzjax.data package.
RECONSTRUCTED_DIR = "reconstructed"

_extracted: list[tuple[tempfile.TemporaryDirectory, pathlib.Path]] = []


def _extract(folder) -> pathlib.Path:
    """Copy a non-file-system resource folder (a zipped install) once into a temporary directory,
    removed when the interpreter exits."""
    if not _extracted:
        tmp = tempfile.TemporaryDirectory(prefix="stzjax-reconstructed-")
        out = pathlib.Path(tmp.name)
        for item in folder.iterdir():
            if item.is_file():
                (out / item.name).write_bytes(item.read_bytes())
        _extracted.append((tmp, out))
    return _extracted[0][1]


def reconstructed_path() -> pathlib.Path:
    """The shipped reconstructed dataset folder, <site-packages or checkout>/stzjax/data/reconstructed.

    Found through importlib.resources, so it is a real directory for a normal, editable or source
    install (a zipped install gets a temporary copy).
    """
    folder = importlib.resources.files(__package__) / RECONSTRUCTED_DIR
    path = folder.resolve() if isinstance(folder, pathlib.Path) else _extract(folder)
    if not (path / SOFTENING_FILE).is_file():
        raise FileNotFoundError(f"{path}: the shipped dataset is not there (it is package data of "
                                "stzjax.data; in a source checkout regenerate it with "
                                "`python data/make_reconstructed.py`)")
    return path
