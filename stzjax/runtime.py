"""The two process-wide settings stzjax needs, made only when asked: importing stzjax changes nothing.

    import stzjax
    stzjax.configure()          # before the first array is made (and before diffrax or equinox is imported)

- float64 (`jax_enable_x64`): the observables are differences of order 1e-6 between numbers of order 1 and the
  solves run at rtol ~1e-10, far below float32's 1e-7. Without it every model evaluation raises
  stzjax.PrecisionError instead of returning float32 results.
- equinox's runtime errors as NaN (`EQX_ON_ERROR=nan`): equinox's checks (diffrax's among them) are host callbacks
  by default, and JAX's persistent compilation cache refuses every program with a host callback, so no element
  solve would be cached on disk. As NaN they are plain array code (every stzjax solve already turns a non-finite
  state into a result code). equinox reads the variable once, when it is imported: configure sets it only where
  equinox is not imported yet and the variable is unset (otherwise the solves are as correct, only not cached).

The command line, the tests, the benchmarks and the notebooks call configure() first. A library that embeds
stzjax and wants neither may set float64 itself (`jax.config.update("jax_enable_x64", True)`).
"""

from __future__ import annotations

import os
import sys


def configure(float64: bool = True, equinox_errors_as_nan: bool = True) -> dict:
    """Switch on float64 and (where still possible) equinox's NaN error mode; returns what each setting is now,
    e.g. {"jax_enable_x64": True, "EQX_ON_ERROR": "nan"}."""
    state = {}
    if equinox_errors_as_nan and "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    state["EQX_ON_ERROR"] = os.environ.get("EQX_ON_ERROR", "raise")
    import jax

    if float64:
        jax.config.update("jax_enable_x64", True)
    state["jax_enable_x64"] = bool(jax.config.read("jax_enable_x64"))
    return state


__all__ = ["configure"]
