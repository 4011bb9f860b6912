"""Result codes of every solve in stzjax, one message per code, and the one way to check them.

A solve never returns a silent NaN: its `result` field holds a `Result` (0 = ok) and its values are
finite placeholders where it failed. `check_result_codes` turns any failure into a `SolveError` that
names the computation and the reason; inference turns it into a rejected proposal instead.
Modelled on diffrax's `RESULTS`: an enumeration whose members carry their message.
"""

from __future__ import annotations

import enum
import jax.numpy as jnp
import numpy as np
from jax import Array


class Result(enum.IntEnum):
    """Result code of a steady-state / table evaluation (stored as int32 in arrays)."""

    OK = 0
    MAX_STEPS = 1
    SOLVER_FAILED = 2
    ROOT_FAILED = 3
    NONFINITE = 4
    OUTSIDE_TABLE = 5
    NO_DRIVE_ROOT = 6

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    Result.OK: "ok",
    Result.MAX_STEPS: "the ODE solve reached max_steps before the end of the interval "
    "(increase max_steps, or use default_solver('stiff') when alpha cosh(x_hat) / w is large)",
    Result.SOLVER_FAILED: "the ODE solver failed (minimum step size, or an implicit stage did not converge)",
    Result.ROOT_FAILED: "the periodic-orbit Newton solve did not converge (or the final orbit is not "
    "periodic to 1e-6); try method='transient'",
    Result.NONFINITE: "a non-finite (NaN or inf) state or Jacobian appeared",
    Result.OUTSIDE_TABLE: "the point lies outside the element table's domain (stzjax.element_table: "
    "alpha/w >= 1e-2, x_hat <= 14, s_hat / s0 <= 0.75); use the direct element solve (element='ode')",
    Result.NO_DRIVE_ROOT: "no unique stress amplitude gives this strain amplitude (the stress-driven element's "
    "strain turns back with the stress, a fold, or the root did not converge); stzjax.solve.steady_state(..., "
    "drive='strain') solves the strain-controlled element directly",
}


class SolveError(RuntimeError):
    """A solve failed; the message names each failed computation or point and the reason."""


def describe_result(code) -> str:
    """Human-readable meaning of a result code (an int, a Result or a 0-d array)."""
    c = int(np.asarray(code))
    try:
        return Result(c).message
    except ValueError:
        return f"unknown result code {c}"


def first_failure(*codes) -> Array:
    """The first code that is not OK (elementwise), else OK: combines the codes of consecutive solves."""
    out = jnp.asarray(Result.OK)
    for c in codes:
        out = jnp.where(out != Result.OK, out, c)
    return out


def check_result_codes(codes, where: str) -> None:
    """Raise SolveError with the solver's messages if any result code is not OK (for callers that must
    never use a placeholder value, e.g. the scenes). `where` names the computation."""
    codes = np.asarray(codes)
    bad = codes != Result.OK
    if np.any(bad):
        raise SolveError(f"{where}: {int(bad.sum())} solves failed: "
                         + "; ".join(describe_result(c) for c in sorted(set(codes[bad].tolist()))))


__all__ = ["Result", "SolveError", "check_result_codes", "describe_result", "first_failure"]
