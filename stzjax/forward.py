"""Forward models sharing one signature: `(params, cond, f) -> Observables`.

`closed` is the paper's closed form; `linear-ode` and `nonlinear-ode` integrate the driven
element to its periodic steady state (stzjax.solve); `nonlinear-table` reads the nonlinear
element's steady state from its Chebyshev table (stzjax.element_table: microseconds a point,
checked against direct solves). Calibration, scenes and the fidelity map swap them through
`observables(..., model=...)`.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from . import closed_form as cf
from .params import Condition, STZParams

MODELS = ("closed", "linear-ode", "nonlinear-ode", "nonlinear-table")


class Observables(eqx.Module):
    """Observables at drive f (dimensionless unless stated); shapes broadcast of (cond, f).

    chi: compactivity; x_hat: amplitude of Omega s / chi; modulus_ratio: mu/mu0;
    softening: mu(f)/mu(0) - 1; m_hat: amplitude of m; compaction: V(f)/V(0) - 1;
    result: 0 where the model evaluated cleanly (always 0 for the closed form), else a
    stzjax.solve result code.
    """

    chi: Array
    x_hat: Array
    modulus_ratio: Array
    softening: Array
    m_hat: Array
    compaction: Array
    result: Array


def check_model(model: str) -> str:
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}: choose one of {', '.join(MODELS)}")
    return model


def _observables(params: STZParams, cond: Condition, f, modulus_ratio, softening, m_hat, result) -> Observables:
    """Observables from a model's modulus ratio, softening and m_hat (chi, x_hat, compaction follow)."""
    return Observables(
        chi=cf.chi(params, cond, f),
        x_hat=cf.x_hat(params, cond, f),
        modulus_ratio=modulus_ratio,
        softening=softening,
        m_hat=m_hat,
        compaction=cf.compaction_from_m_hat(params, cond, f, m_hat),
        result=result,
    )


def closed_observables(params: STZParams, cond: Condition, f) -> Observables:
    f = jnp.asarray(f, dtype=float)
    ratio = cf.modulus_ratio(params, cond, f)
    return _observables(params, cond, f, ratio, cf.softening(params, cond, f), cf.m_hat_linear(params, cond, f),
                        jnp.zeros(jnp.shape(ratio), dtype=jnp.int32))


def observables(params: STZParams, cond: Condition, f, model: str = "closed") -> Observables:
    """Evaluate `model` at (params, cond, f). jit with `model` static."""
    check_model(model)
    if model == "closed":
        return closed_observables(params, cond, f)
    if model == "nonlinear-table":
        return table_observables(params, cond, f)
    return element_observables(params, cond, f, model="linear" if model == "linear-ode" else "nonlinear")


def table_observables(params: STZParams, cond: Condition, f) -> Observables:
    """Observables of the nonlinear element's steady state from stzjax.element_table; result is
    RESULT_OUTSIDE_TABLE where (cond, f) lies outside the table's domain."""
    from . import element_table

    f = jnp.asarray(f, dtype=float)
    ss = element_table.steady_state(params, cond, f)
    return _observables(params, cond, f, ss.modulus_ratio, ss.softening, ss.m_hat, ss.result)


def element_observables(params: STZParams, cond: Condition, f, model: str = "nonlinear", **solve_kw) -> Observables:
    """Observables from the driven element's periodic steady state (stress drive).

    The reference state f -> 0 is the closed form at f = 0, which every element model reaches
    in that limit (tested), so softening = ratio(f) / ratio_closed(0) - 1.
    """
    import jax

    from .solve import steady_state

    f = jnp.asarray(f, dtype=float)
    shape = jnp.broadcast_shapes(f.shape, *(jnp.shape(x) for x in jax.tree_util.tree_leaves(cond)))
    if shape == ():
        ss = steady_state(params, cond, f, model=model, drive="stress", **solve_kw)
    else:
        # The element solves one (cond, f) at a time: broadcast, flatten, vmap, reshape.
        flat = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), shape).reshape(-1)  # noqa: E731
        one = lambda c, fi: steady_state(params, c, fi, model=model, drive="stress", **solve_kw)  # noqa: E731
        ss = jax.vmap(one)(jax.tree_util.tree_map(flat, cond), flat(f))
        ss = jax.tree_util.tree_map(lambda x: x.reshape(shape), ss)
    softening = ss.modulus_ratio / cf.modulus_ratio(params, cond, 0.0) - 1.0
    return _observables(params, cond, f, ss.modulus_ratio, softening, ss.m_hat, ss.result)
