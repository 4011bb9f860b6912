"""Build (and optionally execute) the stzjax notebooks from their plain sources in notebooks/src/.

    .venv/bin/python notebooks/build.py              # write 01_softening.ipynb ... 06_gradients.ipynb; a committed
                                                     # notebook whose cells already match its source is left as it
                                                     # is (outputs kept), a changed one is rewritten without outputs
    .venv/bin/python notebooks/build.py --execute    # write them and run them in full mode (STZJAX_FAST unset),
                                                     # so that the committed files carry their outputs (PNG inline)
    .venv/bin/python notebooks/build.py --execute --only 03 05   # only some notebooks
    .venv/bin/python notebooks/build.py --execute --fast         # quick look (STZJAX_FAST=1); do not commit that
    .venv/bin/python notebooks/build.py --refresh-markdown       # new markdown text, outputs kept (code unchanged)
    .venv/bin/python notebooks/build.py --check      # exit 1, naming each notebook/cell whose committed cells
                                                     # (type and source; outputs and metadata ignored) differ

Each NN_name.ipynb is built from notebooks/src/NN_name.py, plain Python in jupytext's "percent" format (jupytext
is not needed): a header of comments (jupytext's `# ---` block), then cells each opened by a `# %%` line;
`# %% [markdown]` cells hold lines `# text` (a bare `#` is an empty line). A cell's source is its lines less
leading and trailing empty lines. Notebooks use the public API of stzjax only, no physics: tests/test_notebooks.py
checks that, runs each notebook in fast mode (STZJAX_FAST=1) and checks the committed cells against notebooks/src/.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
SRC = HERE / "src"
KERNEL = "python3"
CELL_TIMEOUT_S = 1800  # full mode (the calibration cell runs 4 chains of 2000 NUTS steps)


def parse_percent(path: Path) -> list[tuple[str, str]]:
    """(cell_type, source) of each cell of a percent-format file."""
    cells = []  # (cell_type, lines)
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").split("\n"), start=1):
        if line.startswith("# %%"):
            cells.append(("markdown" if "[markdown]" in line or "[md]" in line else "code", []))
        elif cells:
            if cells[-1][0] == "markdown":
                if line not in ("", "#") and not line.startswith("# "):
                    raise ValueError(f"{path}:{n}: a markdown line must start with '# ' (or be '#')")
                line = line[2:]
            cells[-1][1].append(line)
        elif line.strip() and not line.startswith("#"):  # before the first cell: the header, comments only
            raise ValueError(f"{path}:{n}: code before the first '# %%' cell marker")
    return [(kind, "\n".join(body).strip("\n")) for kind, body in cells]


def make_notebook(cells) -> nbformat.NotebookNode:
    new = {"markdown": new_markdown_cell, "code": new_code_cell}
    nb = new_notebook(cells=[new[kind](src) for kind, src in cells])
    nb.metadata["kernelspec"] = {"name": KERNEL, "display_name": "Python 3 (stzjax)", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def cell_differences(nb, cells) -> list[str]:
    """Where nb's cells (type and source) differ from cells, one line per cell; empty if they match."""
    got, out = [(c.cell_type, c.source) for c in nb.cells], []
    for k in range(max(len(got), len(cells))):
        a, b = (got[k] if k < len(got) else None), (cells[k] if k < len(cells) else None)
        if a != b:
            what = ("missing in the notebook" if a is None else "not in the source" if b is None
                    else "cell type differs" if a[0] != b[0] else "source differs")
            out.append(f"cell {k} ({(b or a)[0]}, {(b or a)[1].split(chr(10))[0][:60]!r}): {what}")
    return out


def execute(nb, fast: bool, timeout: int = CELL_TIMEOUT_S):
    """Run nb in a fresh kernel with cwd notebooks/ (STZJAX_FAST=1 if fast, else unset)."""
    from nbclient import NotebookClient

    env = {k: v for k, v in os.environ.items() if k != "STZJAX_FAST"} | ({"STZJAX_FAST": "1"} if fast else {})
    client = NotebookClient(nb, kernel_name=KERNEL, timeout=timeout, resources={"metadata": {"path": str(HERE)}})
    client.execute(env=env)
    return nb


def check(names) -> int:
    bad = 0
    for n in names:
        target = HERE / f"{n}.ipynb"
        diffs = (cell_differences(nbformat.read(target, as_version=4), parse_percent(SRC / f"{n}.py"))
                 if target.exists() else ["no committed notebook"])
        print("".join(f"{target.name}: {d}\n" for d in diffs), end="", flush=True)
        bad += bool(diffs)
    for orphan in sorted({p.stem for p in HERE.glob("[0-9][0-9]_*.ipynb")} - set(names)):
        print(f"{orphan}.ipynb: no source notebooks/src/{orphan}.py", flush=True)
        bad += 1
    print(f"{bad} notebook(s) differ from notebooks/src/" if bad else f"all {len(names)} match notebooks/src/")
    return int(bad > 0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--execute", action="store_true", help="run each notebook (full mode) and store its outputs")
    ap.add_argument("--fast", action="store_true", help="with --execute: STZJAX_FAST=1 (quick look; do not commit)")
    ap.add_argument("--only", nargs="*", default=None, help="prefixes of notebooks to build (e.g. 01 04)")
    ap.add_argument("--refresh-markdown", action="store_true", help="keep the outputs, replace the markdown cells "
                    "only (refused if a code cell differs from its source: then re-execute)")
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 if a committed notebook's cells differ from its source")
    args = ap.parse_args(argv)
    names = [p.stem for p in sorted(SRC.glob("[0-9][0-9]_*.py"))]
    if args.check:
        return check(names)
    for stem in [n for n in names if not args.only or any(n.startswith(o) for o in args.only)]:
        name, cells = f"{stem}.ipynb", parse_percent(SRC / f"{stem}.py")
        nb, old = make_notebook(cells), (nbformat.read(HERE / name, as_version=4) if (HERE / name).exists() else None)
        if args.refresh_markdown:
            if old is None or [c.cell_type for c in old.cells] != [k for k, _ in cells] or any(
                    a.source != src for a, (k, src) in zip(old.cells, cells) if k == "code"):
                print(f"{name}: code cells changed; re-execute it (--execute --only {name[:2]})", flush=True)
                return 1
            for a, (k, src) in zip(old.cells, cells):
                a.source = src if k == "markdown" else a.source
            nb = old
        elif not args.execute and old is not None and not cell_differences(old, cells):
            print(f"{name}: matches its source, left as it is (outputs kept)", flush=True)
            continue
        if args.execute:
            t = time.perf_counter()
            execute(nb, fast=args.fast)
            print(f"{name}: executed in {time.perf_counter() - t:.1f} s", flush=True)
        elif nb is not old:
            print(f"{name}: cells changed, written without outputs (run --execute before committing)", flush=True)
        nbformat.validate(nb)
        nbformat.write(nb, HERE / name)
        print(f"wrote {HERE / name}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
