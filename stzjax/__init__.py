"""stzjax: STZ model of acoustic softening and compaction of granular packs, in JAX.

Public API (re-exported here): the parameters (STZParams, Condition, make_condition, the reconstruction's
laws), the model vocabulary (MODELS, ELEMENTS), the forward dispatcher (make_forward, observables,
Observables), the solver configuration (SolverConfig), result codes (Result, SolveError), and the modules
closed_form, data, fidelity, forward. The layers above (solve, element_table, resonator, calibration,
scenes) are imported by name: see docs/ARCHITECTURE.md.

Importing stzjax turns on float64 (`jax_enable_x64`): the observables are differences of
order 1e-6 between numbers of order 1, and the ODE tolerances go to 1e-12. Switched off later (or given float32
arrays), the forward dispatcher and the element's solves raise PrecisionError (stzjax.precision), never return
float32 results.
"""

import os

# equinox's runtime checks (diffrax's saveat.ts checks among them) are host callbacks by default, and jax's
# persistent compilation cache refuses every program with a host callback: no element solve was ever cached
# on disk. As NaN they are plain array code (every stzjax solve already turns a non-finite state into a
# result code). Only when the user has not chosen, and only if equinox is not imported yet (it reads the
# variable once, at import).
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from . import closed_form, data, fidelity, forward  # noqa: E402
from .choices import ELEMENTS, MODELS  # noqa: E402
from .forward import Observables, make_forward, observables  # noqa: E402
from .orbit import SolverConfig  # noqa: E402
from .params import (  # noqa: E402
    Condition,
    STZParams,
    make_condition,
    reconstructed_alpha,
    reconstructed_condition,
    reconstructed_v0,
)
from .precision import PrecisionError  # noqa: E402
from .results import Result, SolveError  # noqa: E402
from .version import __version__  # noqa: E402, F401  (stzjax.__version__)

__all__ = [
    "ELEMENTS",
    "MODELS",
    "Condition",
    "Observables",
    "PrecisionError",
    "Result",
    "STZParams",
    "SolveError",
    "SolverConfig",
    "closed_form",
    "data",
    "fidelity",
    "forward",
    "make_condition",
    "make_forward",
    "observables",
    "reconstructed_alpha",
    "reconstructed_condition",
    "reconstructed_v0",
]
