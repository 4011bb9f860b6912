"""Shared figure helpers for the scenes (Agg backend: figures are files, not windows)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def pressure_colors(pressures_mpa):
    """One colour per pressure, dark (low p) to light (high p)."""
    cmap = plt.get_cmap("viridis")
    n = max(len(pressures_mpa) - 1, 1)
    return {p: cmap(0.9 * i / n) for i, p in enumerate(sorted(pressures_mpa))}


def save(fig, out_path):
    """Write fig as a PNG (dpi 150) and close it; returns the path."""
    from pathlib import Path

    from ..files import write_atomic

    out = Path(out_path)
    write_atomic(out, lambda tmp: fig.savefig(tmp, dpi=150, bbox_inches="tight", format="png"))
    plt.close(fig)
    return out


__all__ = ["np", "plt", "pressure_colors", "save"]
