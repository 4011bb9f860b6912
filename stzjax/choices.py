"""The project's vocabulary, defined once: forward models, element evaluations, and the one
"unknown X" check.

    model    closed     the paper's closed form (Eqs. 7-11)
             linear     the linearized driven element, integrated to its periodic steady state
             nonlinear  the nonlinear driven element (Eqs. 4-5)
             auto       the closed form, and the nonlinear element only where the fidelity rule
                        (stzjax.fidelity) says the closed form misses the tolerance
    likelihood  what the calibration of raw resonance sweeps fits (stzjax calibrate --sweeps):
             extracted  the softening and Q^-1 that stzjax.extract fits to every peak (the two-step route)
             sweeps     every resonance curve as recorded (stzjax.calibration.sweep_likelihood)
    drive    what the drive amplitude f (f_hat) is, for every model:
             strain     the in-sample strain amplitude of the mode (what a resonance measures: stzjax.extract's
                        pi u_peak / L) -- the default. The closed form takes the linear element's stress |mu*| f;
                        the table element the stress whose first-harmonic strain is f (a root per point); the
                        ode element is strain-controlled.
             stress     a stress amplitude modulus0 f (the model card's first convention). Kept to reproduce
                        results made under it, and for a drive that really is a force (a stress-controlled
                        rheometer); a resonance's f is not one.
    element  how an element model is evaluated (nonlinear and auto; the linear model is always "ode"):
             table      the nonlinear element's Chebyshev table (stzjax.element_table; microseconds
                        a point, checked against direct solves) -- the default
             ode        a direct diffrax solve of every point (stzjax.solve)

The library (stzjax.forward), the CLI (predict, scene, fit, calibrate, compare) and the TOML configs
all use these names.
"""

from __future__ import annotations

from collections.abc import Iterable

MODELS = ("closed", "linear", "nonlinear", "auto")
LIKELIHOODS = ("extracted", "sweeps")
ELEMENTS = ("table", "ode")
DRIVES = ("strain", "stress")
#: What f is when nothing says otherwise: the strain amplitude a resonance measures (issue 25).
DEFAULT_DRIVE = "strain"
#: The element evaluation used when none is given (what makes NUTS on the nonlinear model affordable).
DEFAULT_ELEMENT = "table"
#: Models that solve the driven element somewhere (and so take an element choice).
ELEMENT_MODELS = ("linear", "nonlinear", "auto")


def check_choice(what: str, value, choices: Iterable):
    """value if it is one of choices, else ValueError naming `what` and listing the choices."""
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}: choose one of {', '.join(map(str, choices))}")
    return value


def resolve_element(model: str, element: str | None) -> str:
    """The element evaluation of `model`: the linear model has no table, so it is always "ode"; None gives
    DEFAULT_ELEMENT for the others. The closed form evaluates no element ("table" is returned and unused)."""
    check_choice("model", model, MODELS)
    if element is not None:
        check_choice("element", element, ELEMENTS)
    if model == "linear":
        if element == "table":
            raise ValueError("the linear element has no table: use element 'ode' (or the closed form, which it "
                             "equals in steady state)")
        return "ode"
    return DEFAULT_ELEMENT if element is None else element


__all__ = [
    "DEFAULT_DRIVE", "DEFAULT_ELEMENT", "DRIVES", "ELEMENTS", "LIKELIHOODS", "MODELS", "check_choice", "resolve_element",
]
