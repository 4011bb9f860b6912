"""stzjax: STZ model of acoustic softening and compaction of granular packs, in JAX.

    import stzjax
    stzjax.configure()       # float64 and equinox's NaN error mode (stzjax.runtime): importing changes nothing

Public API (here, imported on first use): the parameters (STZParams, Condition, make_condition, the
reconstruction's laws), the model vocabulary (MODELS, ELEMENTS), the forward model (make_forward, observables,
Observables), the solver configuration (SolverConfig), result codes (Result, SolveError), PrecisionError, and the
modules closed_form, data, fidelity, forward. The layers above (solve, element_table, resonator, calibration,
scenes) are imported by name: see docs/ARCHITECTURE.md.
"""

import importlib

from .runtime import configure  # noqa: F401  (in __all__)
from .version import __version__  # noqa: F401  (stzjax.__version__)

#: public name -> the module it lives in; imported when first asked for, so that `import stzjax` imports no JAX
_NAMES = {
    "ELEMENTS": "choices", "MODELS": "choices",
    "Observables": "forward", "make_forward": "forward", "observables": "forward",
    "SolverConfig": "orbit",
    "Condition": "params", "STZParams": "params", "make_condition": "params", "reconstructed_alpha": "params",
    "reconstructed_condition": "params", "reconstructed_v0": "params",
    "PrecisionError": "precision",
    "Result": "results", "SolveError": "results",
}
_MODULES = ("closed_form", "data", "fidelity", "forward")


def __getattr__(name):
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    if name in _NAMES:
        return getattr(importlib.import_module(f"{__name__}.{_NAMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


__all__ = sorted([*_NAMES, *_MODULES, "configure"])
