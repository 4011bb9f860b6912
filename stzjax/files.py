"""Writing result files so that an interrupted run loses nothing.

A run killed or stopped with Ctrl-C while it writes must never leave a truncated `posterior.nc` (or report, or
results file) where a good one was: every file is written under a temporary name in the same folder and renamed
over the old one (an atomic replace on POSIX and Windows), and a set of files that belong together (a
calibration's posterior, summary, checks and report) is written whole into a staging folder first and moved in
only once all of it exists.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Iterator

#: Prefix of the temporaries (a leftover one, from a power cut, is recognisable and safe to delete).
PARTIAL_PREFIX = ".partial-"


def write_atomic(path, write: Callable[[Path], object]) -> Path:
    """Call write(tmp) on a temporary path next to `path`, then rename it over `path`. If write raises (or the
    run is interrupted), the temporary is removed and `path` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f"{PARTIAL_PREFIX}{path.name}.", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        write(tmp)
        # mkstemp makes the file private (0o600): give it the replaced file's mode, else what open() would give
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path, text: str) -> Path:
    return write_atomic(path, lambda t: t.write_text(text, encoding="utf-8"))


@contextlib.contextmanager
def staged_folder(out) -> Iterator[Path]:
    """Yield an empty staging folder next to `out`; when the block ends normally, move every file written there
    into `out` (renames, after all of them exist), replacing files of the same name; when it raises (Ctrl-C
    included), delete the staging folder, so that `out` keeps its previous, complete files."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f"{PARTIAL_PREFIX}{out.name}.", dir=out.parent))
    try:
        yield stage
        out.mkdir(parents=True, exist_ok=True)
        for src in sorted(stage.rglob("*")):
            if src.is_file():
                dst = out / src.relative_to(stage)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def moved(paths: dict, stage: Path, out: Path) -> dict:
    """The same {name: path} with paths under `stage` mapped to where staged_folder moved them (under `out`)."""
    def where(p):
        p = Path(p)
        try:
            return Path(out) / p.relative_to(stage)
        except ValueError:
            return p

    return {k: where(v) for k, v in paths.items()}


__all__ = [
    "staged_folder", "write_atomic", "write_text_atomic",
]
