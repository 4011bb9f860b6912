"""stzjax: STZ model of acoustic softening and compaction of granular packs, in JAX.

Modules: params, closed_form, forward, fidelity, data (imported here); element, solve,
harmonics, element_table, resonator, calibration, report, scenes (import them by name: they pull in
diffrax, optimistix or numpyro).

Importing stzjax turns on float64 (`jax_enable_x64`): the observables are differences of
order 1e-6 between numbers of order 1, and the ODE tolerances go to 1e-12.
"""

import jax

jax.config.update("jax_enable_x64", True)

from . import closed_form, data, fidelity, forward  # noqa: E402
from .params import (  # noqa: E402
    Condition,
    STZParams,
    make_condition,
    reconstructed_alpha,
    reconstructed_condition,
    reconstructed_v0,
)

__all__ = [
    "Condition",
    "STZParams",
    "closed_form",
    "data",
    "fidelity",
    "forward",
    "make_condition",
    "reconstructed_alpha",
    "reconstructed_condition",
    "reconstructed_v0",
]
__version__ = "0.1.0"
