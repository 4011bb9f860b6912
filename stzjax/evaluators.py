"""The observables of one model evaluation, and the three evaluators that produce them.

Every evaluator has the signature `(params, cond, f, drive=...) -> Observables`, shapes broadcast of (cond, f), f
the drive amplitude in the convention `drive` (stzjax.choices.DRIVES; default the strain amplitude):

    closed_observables   the paper's closed form (never fails)
    element_observables  the driven element's periodic steady state, solved with diffrax (stzjax.solve)
    table_observables    the nonlinear element's steady state from its Chebyshev table (stzjax.element_table)

chi, x_hat and compaction follow from a model's modulus ratio, softening and m_hat in one place
(`from_steady_state`). Choosing between evaluators, per point and by name, is stzjax.forward's job.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from . import closed_form as cf
from . import element_table
from .choices import DEFAULT_DRIVE, DRIVES, check_choice
from .orbit import SolverConfig
from .params import Condition, STZParams, take_rows
from .results import Result
from .solve import steady_state, steady_state_batch


class Observables(eqx.Module):
    """Observables at drive f (dimensionless unless stated); shapes broadcast of (cond, f).

    chi: compactivity; x_hat: amplitude of Omega s / chi (s the closed form's stress amplitude at the drive,
    closed_form.drive_stress); modulus_ratio: mu/mu0;
    softening: mu(f)/mu(0) - 1; m_hat: amplitude of m; compaction: V(f)/V(0) - 1;
    q_inverse: the STZ internal friction Q^-1 = tan delta = -Im mu* / Re mu* (first harmonic; for the stress-driven
    element J'' / J', the same ratio);
    result: 0 (Result.OK) where the model evaluated cleanly (always 0 for the closed form), else a
    stzjax.results.Result code (values there are finite placeholders).
    """

    chi: Array
    x_hat: Array
    modulus_ratio: Array
    softening: Array
    m_hat: Array
    compaction: Array
    q_inverse: Array
    result: Array

    @property
    def ok(self) -> Array:
        """True where the point evaluated cleanly and its softening, compaction and Q^-1 are finite."""
        return ((jnp.asarray(self.result) == Result.OK) & jnp.isfinite(self.softening) & jnp.isfinite(self.compaction)
                & jnp.isfinite(self.q_inverse))


def from_steady_state(params: STZParams, cond: Condition, f, modulus_ratio, softening, m_hat, q_inverse,
                      result, drive: str = DEFAULT_DRIVE) -> Observables:
    """Observables from a model's modulus ratio, softening, m_hat and Q^-1 (chi, x_hat, compaction follow)."""
    return Observables(
        chi=cf.chi(params, cond, f),
        x_hat=cf.x_hat(params, cond, f, drive),
        modulus_ratio=modulus_ratio,
        softening=softening,
        m_hat=m_hat,
        compaction=cf.compaction_from_m_hat(params, cond, f, m_hat),
        q_inverse=q_inverse,
        result=result,
    )


def closed_observables(params: STZParams, cond: Condition, f, drive: str = DEFAULT_DRIVE) -> Observables:
    """The paper's closed form (Eqs. 7-11); m_hat and the compaction at the drive's stress amplitude
    (closed_form.drive_stress: |mu*| f for the strain drive)."""
    f = jnp.asarray(f, dtype=float)
    ratio = cf.modulus_ratio(params, cond, f)
    return from_steady_state(params, cond, f, ratio, cf.softening(params, cond, f),
                             cf.m_hat_linear(params, cond, f, drive), cf.q_inverse(params, cond, f),
                             jnp.zeros(jnp.shape(ratio), dtype=jnp.int32), drive)


def table_observables(params: STZParams, cond: Condition, f, group=None, drive: str = DEFAULT_DRIVE) -> Observables:
    """The nonlinear element's steady state from stzjax.element_table; result is Result.OUTSIDE_TABLE where
    (cond, f) lies outside the table's domain. group: None, or an (n,) int array when cond holds one row
    per experimental condition and point i belongs to row group[i] (the table is then evaluated per
    condition once). drive "strain": the stress-driven element at the stress whose first-harmonic strain is f
    (element_table.strain_steady_state; Result.NO_DRIVE_ROOT where that stress is not unique); "stress": at
    s_hat = modulus0 f (element_table.steady_state)."""
    check_choice("drive", drive, DRIVES)
    f = jnp.asarray(f, dtype=float)
    evaluate = element_table.strain_steady_state if drive == "strain" else element_table.steady_state
    ss = evaluate(params, cond, f, group=group)
    return from_steady_state(params, take_rows(cond, group), f, ss.modulus_ratio, ss.softening, ss.m_hat,
                             ss.tan_delta, ss.result, drive)


def element_observables(params: STZParams, cond: Condition, f, kind: str = "nonlinear",
                        config: SolverConfig | None = None, drive: str = DEFAULT_DRIVE, **options) -> Observables:
    """Observables from the driven element's periodic steady state (stzjax.solve): strain-controlled (gamma = f sin
    wt) for drive "strain", stress-controlled (s = modulus0 f sin wt) for "stress".

    kind: the element's kind (element.KINDS), "nonlinear" or "linear". config / options: a stzjax.orbit.SolverConfig and field overrides.
    The reference state f -> 0 is the closed form at f = 0, which every element model reaches in that
    limit (tested), so softening = ratio(f) / ratio_closed(0) - 1.
    """
    check_choice("drive", drive, DRIVES)
    config = SolverConfig.from_options(config, **options)
    f = jnp.asarray(f, dtype=float)
    shape = jnp.broadcast_shapes(f.shape, *(jnp.shape(x) for x in jax.tree_util.tree_leaves(cond)))
    if shape == ():
        ss = steady_state(params, cond, f, kind=kind, drive=drive, config=config)
    else:
        ss = steady_state_batch(params, cond, f, kind=kind, drive=drive, config=config)
    softening = ss.modulus_ratio / cf.modulus_ratio(params, cond, 0.0) - 1.0
    return from_steady_state(params, cond, f, ss.modulus_ratio, softening, ss.m_hat, ss.tan_delta, ss.result, drive)


__all__ = [
    "Observables", "closed_observables", "element_observables", "table_observables",
]
