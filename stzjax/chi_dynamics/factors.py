"""Element factors per drive level: the driven element's steady state over closed form as Chebyshev series in chi."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from .. import closed_form as cf
from ..choices import MODELS, check_choice
from ..element import TWO_PI
from ..fidelity import DEFAULT_TOL
from ..forward import Forward, make_forward
from ..orbit import SolverConfig
from ..params import Condition, STZParams
from ..jit import compiled
from ..results import Result
from ..solve import choose_config, is_concrete, steady_state

from .law import DEFAULT_F_REF, Drive, level_stress, m_hat_at, modulus_ratio_at, plastic_power

#: Default tolerances of the fidelity rule (model "auto"): fidelity.DEFAULT_TOL, as `stzjax predict`.
AUTO_TOL = DEFAULT_TOL
N_FACTORS = 3  # P, mu/mu0, m_hat


class ElementFactors(eqx.Module):
    """Element / closed-form factors of (P, mu/mu0, m_hat) per drive level as Chebyshev series in chi.

    coef: (n_levels, n_nodes, 3) Chebyshev coefficients on [chi_lo, chi_hi] (n_nodes = 1 and coef 1: the
    closed form exactly). result: first element-solve failure (0 ok)."""

    coef: Array
    chi_lo: Array
    chi_hi: Array
    result: Array


def closed_factors(n_levels: int) -> ElementFactors:
    """The closed form as factors: one coefficient, 1 (Clenshaw then returns exactly 1)."""
    return ElementFactors(coef=jnp.ones((n_levels, 1, N_FACTORS)), chi_lo=jnp.asarray(0.0), chi_hi=jnp.asarray(1.0),
                          result=jnp.asarray(Result.OK, dtype=jnp.int32))


def chebyshev_value(coef, x) -> Array:
    """sum_k coef[k] T_k(x) (Clenshaw), coef (n, ...) over the leading axis, x in [-1, 1]."""
    b1 = jnp.zeros_like(coef[0])
    b2 = jnp.zeros_like(coef[0])
    for k in range(coef.shape[0] - 1, 0, -1):
        b1, b2 = coef[k] + 2.0 * x * b1 - b2, b1
    return coef[0] + x * b1 - b2


def factors_at(factors: ElementFactors, k, chi) -> Array:
    """(3,) factors of (P, mu/mu0, m_hat) at level k and compactivity chi."""
    x = (2.0 * chi - factors.chi_lo - factors.chi_hi) / (factors.chi_hi - factors.chi_lo)
    return chebyshev_value(factors.coef[k], x)


def with_chi(params: STZParams, chi) -> STZParams:
    """params whose closed_form.chi is chi at every drive (chi0 = chi, chi1 = 0): the element then runs at a
    given compactivity (stzjax.solve.steady_state holds chi = closed_form.chi(f) fixed)."""
    z = jnp.zeros_like(jnp.asarray(chi, dtype=float))
    return eqx.tree_at(lambda p: (p.chi0, p.chi1_S, p.chi1_P), params, (jnp.asarray(chi, dtype=float), z, z))


def chi_bounds(params: STZParams, cond: Condition, drive: Drive, chi_init) -> tuple[Array, Array]:
    """[lo, hi] that chi cannot leave: the hull of chi_init, chi0 and the levels' chi_ss (each level moves chi
    monotonically toward its chi_ss, the recovery toward chi0)."""
    ss = cf.chi(params, cond, drive.levels)
    lo = jnp.minimum(jnp.minimum(jnp.min(ss), chi_init), cf.chi(params, cond, 0.0))
    hi = jnp.maximum(jnp.max(ss), chi_init)
    hi = jnp.maximum(hi, lo + 1e-6)  # a degenerate interval (no drive) still maps to [-1, 1]
    return lo, hi


def element_factors(params: STZParams, cond: Condition, drive: Drive, model: "str | Forward", chi_init=None, *,
                    n_nodes: int = 12, tol=None, config: SolverConfig | None = None) -> ElementFactors:
    """Factors element / closed form of (P, mu/mu0, m_hat) per level of `drive`, from the driven element's
    periodic steady state (stzjax.solve.steady_state, stress drive) at n_nodes Chebyshev nodes in chi over
    chi_bounds.

    model: a stzjax.forward.Forward or its name: "closed" (factors 1), "linear" / "nonlinear" (that element at every level with f > 0), "auto" (the
    nonlinear element where auto's rule, stzjax.forward.Forward.element_mask at (params, cond, f_k), says the
    closed form misses tol, default AUTO_TOL; the closed form elsewhere). Levels with f = 0 keep the closed form (exact there: no
    drive, P = 0, m_hat = 0). config: the element's SolverConfig (default: chosen from the stiffest node when the
    inputs are concrete, else the nonstiff default). One compiled, vmapped batch of n_levels * n_nodes solves.
    The element solves' first failure is the factors' result (the factors are then 1)."""
    if isinstance(model, Forward):  # its rule's tolerances and its ode element's SolverConfig, unless given here
        tol = model.tol if tol is None else tol
        config = model.config if config is None else config
        model = model.model
    check_choice("model", model, MODELS)
    if model == "closed":
        return closed_factors(drive.levels.shape[0])
    chi_init = cf.chi(params, cond, 0.0) if chi_init is None else jnp.asarray(chi_init, dtype=float)
    if config is None:
        config = SolverConfig()
        if is_concrete((params, cond, drive, chi_init)):
            lo, _ = chi_bounds(params, cond, drive, chi_init)
            config = choose_config(with_chi(params, lo), cond, jnp.max(drive.levels), config)
    tol = AUTO_TOL if tol is None else tol
    tol_key = tuple(sorted(tol.items())) if isinstance(tol, dict) else float(tol)
    return compiled(_factors_impl, model=model, n_nodes=int(n_nodes), config=config, tol_key=tol_key)(
        params, cond, drive, chi_init)


def _factors_impl(params, cond, drive, chi_init, model, n_nodes, config, tol_key):
    tol = dict(tol_key) if isinstance(tol_key, tuple) else tol_key
    lo, hi = chi_bounds(params, cond, drive, chi_init)
    j = jnp.arange(n_nodes)
    chi_nodes = 0.5 * (lo + hi) + 0.5 * (hi - lo) * jnp.cos(jnp.pi * (j + 0.5) / n_nodes)
    on = drive.levels > 0
    # levels without drive are solved at f_ref (any positive drive: their factors are replaced by 1 below)
    f_eval = jnp.where(on, drive.levels, DEFAULT_F_REF)
    fwd = make_forward(model)

    def one(chi, f):
        # the stress-driven element at the level's stress (law.level_stress): the factors correct the law's linear
        # element at the same stress
        f_stress = level_stress(params, cond, f) / cond.modulus0
        ss = steady_state(with_chi(params, chi), cond, f_stress, kind=fwd.element_kind, drive="stress",
                          config=config)
        p_el = ss.dissipation * cond.omega / TWO_PI
        vals = jnp.stack([p_el / plastic_power(params, cond, chi, f),
                          ss.modulus_ratio / modulus_ratio_at(params, cond, chi),
                          ss.m_hat / m_hat_at(params, cond, chi, f)])
        return vals, ss.result

    chi_g, f_g = jnp.meshgrid(chi_nodes, f_eval)  # (n_levels, n_nodes)
    vals, codes = jax.vmap(jax.vmap(one))(chi_g, f_g)  # (n_levels, n_nodes, 3), (n_levels, n_nodes)
    use = on & fwd.element_mask(params, cond, drive.levels, tol=tol)
    # Chebyshev coefficients from the values at the first-kind nodes (a discrete cosine transform)
    dct = jnp.cos(jnp.pi * jnp.outer(j, j + 0.5) / n_nodes) * (2.0 / n_nodes)
    coef = jnp.einsum("kj,ljf->lkf", dct, vals).at[:, 0].multiply(0.5)
    flat = jnp.where(use[:, None], codes, Result.OK).reshape(-1)
    code = jnp.where(jnp.any(flat != Result.OK), flat[jnp.argmax(flat != Result.OK)], Result.OK)  # the first failure
    ones = jnp.zeros_like(coef).at[:, 0].set(1.0)
    coef = jnp.where(use[:, None, None] & (code == Result.OK), coef, ones)
    return ElementFactors(coef=coef, chi_lo=lo, chi_hi=hi, result=jnp.asarray(code, dtype=jnp.int32))


__all__ = [
    "AUTO_TOL", "ElementFactors", "element_factors", "factors_at",
]
