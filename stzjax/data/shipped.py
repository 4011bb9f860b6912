"""The shipped data: `reconstructed_path` (the dataset, package data stzjax/data/reconstructed) and `sweeps_path`
(synthetic raw resonance sweeps, stzjax/data/sweeps_synthetic).

The folders are package data (they are in the wheel), so `stzjax calibrate` with no dataset works from any
install, not only from a source checkout. Their files are made by data/make_reconstructed.py and data/make_sweeps.py.
"""

from __future__ import annotations

import importlib.resources
import pathlib
import tempfile

from .read import SOFTENING_FILE

__all__ = [
    "reconstructed_path", "sweeps_path",
]

#: Name of the shipped dataset's folder inside the stzjax.data package.
RECONSTRUCTED_DIR = "reconstructed"
#: Name of the shipped synthetic sweep folder inside the stzjax.data package.
SWEEPS_DIR = "sweeps_synthetic"

_extracted: dict[str, tuple[tempfile.TemporaryDirectory, pathlib.Path]] = {}


def _extract(folder, name: str) -> pathlib.Path:
    """Copy a non-file-system resource folder (a zipped install) once into a temporary directory,
    removed when the interpreter exits."""
    if name not in _extracted:
        tmp = tempfile.TemporaryDirectory(prefix=f"stzjax-{name}-")
        out = pathlib.Path(tmp.name)
        for item in folder.iterdir():
            if item.is_file():
                (out / item.name).write_bytes(item.read_bytes())
        _extracted[name] = (tmp, out)
    return _extracted[name][1]


def _package_folder(name: str) -> pathlib.Path:
    folder = importlib.resources.files(__package__) / name
    return folder.resolve() if isinstance(folder, pathlib.Path) else _extract(folder, name)


def reconstructed_path() -> pathlib.Path:
    """The shipped reconstructed dataset folder, <site-packages or checkout>/stzjax/data/reconstructed.

    Found through importlib.resources, so it is a real directory for a normal, editable or source
    install (a zipped install gets a temporary copy).
    """
    path = _package_folder(RECONSTRUCTED_DIR)
    if not (path / SOFTENING_FILE).is_file():
        raise FileNotFoundError(f"{path}: the shipped dataset is not there (it is package data of "
                                "stzjax.data; in a source checkout regenerate it with "
                                "`python data/make_reconstructed.py`)")
    return path


def sweeps_path() -> pathlib.Path:
    """The shipped synthetic resonance sweeps (resonance.csv, metadata.json; labelled synthetic), the input of
    `stzjax extract`: <site-packages or checkout>/stzjax/data/sweeps_synthetic."""
    path = _package_folder(SWEEPS_DIR)
    if not (path / "resonance.csv").is_file():
        raise FileNotFoundError(f"{path}: the shipped sweeps are not there (package data of stzjax.data; in a source "
                                "checkout regenerate them with `python data/make_sweeps.py`)")
    return path
