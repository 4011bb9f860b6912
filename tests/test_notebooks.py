"""The notebooks run top to bottom (fast mode), carry their outputs, and contain no physics.

Each notebook in notebooks/ is executed with nbclient in a fresh "python3" kernel, cwd notebooks/,
STZJAX_FAST=1 (small grids and sample counts); any failing cell fails the test. The committed
files are checked for at least one PNG output each (the figures a reader of the repository sees),
a leading markdown cell naming what it shows and the paper figure it mirrors, and code cells
that call stzjax instead of writing physics. Each notebook's cells live in a plain percent-format source,
notebooks/src/NN_name.py, from which notebooks/build.py regenerates the .ipynb; the committed cells (types and
sources) are checked against those sources without running a kernel.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb"))
SOURCES = sorted((NB_DIR / "src").glob("[0-9][0-9]_*.py"))
EXPECTED = ("01_softening", "02_compaction", "03_hysteresis_resonance", "04_calibration",
            "05_speed_accuracy", "06_gradients", "07_compaction_time")
#: a hang guard: under CI's contention (three workers, two cores) notebook 07's calibration cell took > 240 s
#: against 109 s for the whole notebook alone on a cold cache.
CELL_TIMEOUT_S = 900
#: tokens of the STZ physics (Eqs. 4-11): a notebook calls stzjax for these, it never writes them.
PHYSICS_TOKENS = ("tanh(", "cosh(", "sinh(", "exp(-", "exp(1/", "arctanh(")


def _read(path):
    return nbformat.read(path, as_version=4)


def _build_module():
    """notebooks/build.py as a module (its percent-format parser), loaded by path."""
    spec = importlib.util.spec_from_file_location("stzjax_notebooks_build", NB_DIR / "build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_all_notebooks_present():
    names = [p.stem for p in NOTEBOOKS]
    assert names == list(EXPECTED), f"notebooks/ holds {names}; expected {list(EXPECTED)} (run notebooks/build.py)"


def test_every_source_has_a_notebook_and_vice_versa():
    sources, notebooks = [p.stem for p in SOURCES], [p.stem for p in NOTEBOOKS]
    assert sources == notebooks, (f"notebooks/src/ holds {sources}, notebooks/ holds {notebooks}: each NN_name.ipynb "
                                  "is built from notebooks/src/NN_name.py by notebooks/build.py")


@pytest.mark.parametrize("src", SOURCES, ids=[p.stem for p in SOURCES])
def test_committed_cells_match_source(src):
    """Cell types and sources of the committed notebook equal its source file (outputs, metadata ignored)."""
    build = _build_module()
    path = NB_DIR / f"{src.stem}.ipynb"
    assert path.exists(), f"{path.name} is missing: run `notebooks/build.py --execute --only {src.stem[:2]}`"
    nb, cells = _read(path), build.parse_percent(src)
    got = [(c.cell_type, c.source) for c in nb.cells]
    assert got == cells, (f"{path.name} differs from notebooks/src/{src.name}: {build.cell_differences(nb, cells)}; "
                          f"re-execute it (`.venv/bin/python notebooks/build.py --execute --only {src.stem[:2]}`)")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_notebook_has_figures_and_intro(path):
    nb = _read(path)
    first = nb.cells[0]
    assert first.cell_type == "markdown", f"{path.name}: the first cell must be markdown"
    text = first.source
    assert text.lstrip().startswith("#"), f"{path.name}: the first cell must start with a title"
    assert "What this shows" in text, f"{path.name}: the first cell must say what the notebook shows"
    assert ("Fig." in text) or ("No paper figure" in text), f"{path.name}: the first cell must name the paper figure"
    n_png = sum(1 for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                if "image/png" in o.get("data", {}))
    assert n_png >= 1, (f"{path.name}: no PNG output in the committed notebook; "
                        "run `.venv/bin/python notebooks/build.py --execute` and commit the result")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, f"{path.name}: the committed notebook carries an error output"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_no_physics_in_code_cells(path):
    nb = _read(path)
    for i, c in enumerate(nb.cells):
        if c.cell_type != "code":
            continue
        for tok in PHYSICS_TOKENS:
            assert tok not in c.source, (f"{path.name}, cell {i}: contains {tok!r}: call the stzjax library "
                                         "instead of writing physics in a notebook")


@pytest.mark.examples
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_in_fast_mode(path, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("STZJAX_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = _read(path)
    for c in nb.cells:  # run from a clean slate: outputs of the committed file are not reused
        if c.cell_type == "code":
            c.outputs, c.execution_count = [], None
    client = NotebookClient(nb, kernel_name="python3", timeout=CELL_TIMEOUT_S,
                            resources={"metadata": {"path": str(NB_DIR)}})
    t = time.perf_counter()
    client.execute()  # raises CellExecutionError naming the failing cell
    elapsed = time.perf_counter() - t
    n_png = sum(1 for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                if "image/png" in o.get("data", {}))
    assert n_png >= 1, f"{path.name}: executed without producing a figure"
    print(f"{path.name}: {elapsed:.1f} s in fast mode")
