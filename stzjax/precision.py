"""float64 as a checked precondition. stzjax.configure() switches on jax_enable_x64; a caller that does not (or
switches it off afterwards, or passes float32 arrays) would otherwise get float32 results silently: the observables are differences
of order 1e-6 between numbers of order 1 and the solves run at rtol ~1e-10, both far below float32's 1e-7. The entry
points (the forward dispatcher, the element's steady state) call require_float64 at trace time: no cost in compiled
code."""

from __future__ import annotations

import jax
import jax.numpy as jnp


class PrecisionError(TypeError):
    """Raised when float64 is off or an input is float32 (or narrower): stzjax computes in float64 only."""


def require_float64(where: str, *trees) -> None:
    """Raise PrecisionError naming `where` unless jax_enable_x64 is on and every floating leaf of `trees` is 64-bit."""
    if not jax.config.read("jax_enable_x64"):
        raise PrecisionError(
            f"{where} needs float64, but jax_enable_x64 is off (call stzjax.configure() before creating arrays, or "
            "jax.config.update('jax_enable_x64', True)); float32 cannot resolve the model's differences of order 1e-6 "
            "nor meet the solver tolerances (rtol ~1e-10)")
    for tree in trees:
        for x in jax.tree.leaves(tree):
            dt = getattr(x, "dtype", None)
            if dt is not None and jnp.issubdtype(dt, jnp.floating) and jnp.finfo(dt).bits < 64:
                raise PrecisionError(f"{where} needs float64 inputs, got a {dt} array (shape {jnp.shape(x)}): "
                                     "pass float64 arrays (float32 cannot meet the solver tolerances, rtol ~1e-10)")


__all__ = ["PrecisionError", "require_float64"]
