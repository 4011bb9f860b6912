"""Display helpers shared by the notebooks (imported by their first cell; no physics here).

Importing it calls stzjax.configure() (float64, equinox's NaN error mode) and turns on the persistent compilation
cache (stzjax.cache).
FAST: True when the test suite runs the notebooks (STZJAX_FAST=1: small grids, few samples).
ROOT: the repository root (the folder holding pyproject.toml). show(fig): a figure inline as PNG.
fmt(df): numeric columns as text for display. stack_conditions(*conds): S and P rows in one batch.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are rendered to PNG and displayed inline by show()
import stzjax  # noqa: E402

stzjax.configure()  # float64 and equinox's NaN error mode (stzjax.runtime), before any notebook makes an array
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from IPython.display import Image, display  # noqa: E402

from stzjax.cache import enable_compilation_cache  # noqa: E402

FAST = os.environ.get("STZJAX_FAST") == "1"
# Compiled solves and NUTS kernels from disk (the CLI and the tests use the same folder): a rerun skips
# the compiles that dominate a notebook's first execution.
enable_compilation_cache()
ROOT = Path.cwd().resolve()
while not (ROOT / "pyproject.toml").exists() and ROOT != ROOT.parent:
    ROOT = ROOT.parent
pd.set_option("display.precision", 4)
pd.set_option("display.width", 140)


def show(fig, dpi=90):
    """Display a matplotlib figure inline as a PNG and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    display(Image(data=buf.getvalue(), format="png"))


def fmt(df, formats=None, default="{:.4g}", na="-"):
    """A copy of df with numeric columns as text (formats: column -> format string) for display."""
    out, formats = df.copy(), formats or {}
    for col in out.columns:
        if pd.api.types.is_numeric_dtype(out[col]) and not pd.api.types.is_bool_dtype(out[col]):
            f = formats.get(col, default)
            out[col] = [f.format(v) if np.isfinite(v) else na for v in out[col].astype(float)]
    return out


def stack_conditions(*conds):
    """Concatenate batched stzjax Conditions (S and P rows in one batch: is_p is a float leaf)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate([jnp.atleast_1d(x) for x in xs]), *conds)


__all__ = ["FAST", "ROOT", "fmt", "plt", "show", "stack_conditions"]
