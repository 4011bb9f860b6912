"""A measured compaction time series: the exact per-level solution of the closed-form law behind it (relaxed_chi), on
per-condition plans (SeriesPlan, stzjax.data.series_plan: the rows as levels and observations), the calibration's path."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .. import closed_form as cf
from ..data.series_plan import SeriesPlan, level_starts, series_plan, stack_plans  # noqa: F401 (re-exported)
from ..params import Condition, STZParams
from ..solve import is_concrete

from .law import ChiLaw, Drive, m_hat_at, make_drive, plastic_power, rate_constant, volume_change

#: Gauss-Legendre nodes of the quadrature in `relaxed_chi` and the most Newton iterations (relaxed_chi against
#: averaged_history at rtol 1e-12: <= 2.2e-11 in chi, the reference's own error, for tau_chi = 0.1 s .. 1e5 s;
#: tests/test_compaction_time.py).
QUAD_NODES = 8
NEWTON_STEPS = 16
#: |1/chi - 1/chi_ss| at a level's start beyond which relaxed_chi reports ok = False: up to it the 8-node
#: quadrature is checked to 1e-12 in chi against 48 nodes wherever the iteration converged (the paper's values
#: give <= 4; tests/test_compaction_time.py).
DELTA_MAX = 8.0


def series_drive(t_s, f_hat) -> Drive:
    """The drive of a measured series (rows sorted by time): it changes at every row whose f_hat differs from the
    row before (the first row starts the first level), and the level is that row's f_hat (the drive in force
    at t_s). t_s: (n,) s strictly increasing; f_hat: (n,) >= 0 (stzjax.data.series_plan.level_starts)."""
    return make_drive(*level_starts(t_s, f_hat))


def _excess_integrand(u, a):
    """g(u) = (e^u / (1 + a u)^2 - 1) / u, smooth through u = 0 (-> 1 - 2a)."""
    small = jnp.abs(u) < 1e-12
    us = jnp.where(small, 1.0, u)
    return jnp.where(small, 1.0 - 2.0 * a, jnp.expm1(us - 2.0 * jnp.log1p(a * us)) / us)


def _relax(delta0, tau, a):
    """(delta, converged) after a time tau (in units of 1 / lambda_ss) from delta0, delta = 1/chi - 1/chi_ss,
    under d delta / d tau = -(1 + a delta)^2 e^-delta delta (a = chi_ss): the root of
    T(delta) = ln(delta0 / delta) + int_delta^delta0 g(u) du = tau (g: _excess_integrand; T decreases
    monotonically from 0 at delta0 to +inf at 0).

    Safeguarded Newton on constants (no gradient flows through the iteration): the root stays bracketed in
    s = ln|delta| (for delta > 0, g >= 0 and the concavity of T(s) give s0 - tau <= s <= the tangent's and the
    late-time asymptote's roots; for delta < 0 the reverse); a step is Newton's in s where |delta| < 1 (T ~ -s
    there) and in x = e^delta above (T ~ -x / ((1 + a delta)^2 delta): the exponential is linear in x), and a
    bisection wherever Newton would leave the bracket. A last Newton step on the live inputs carries the
    implicit-function derivative. converged: |T - tau| <= 1e-10 (1 + tau) and |delta0| <= DELTA_MAX (where the
    QUAD_NODES-point quadrature is checked)."""
    x, w = np.polynomial.legendre.leggauss(QUAD_NODES)
    x, w = jnp.asarray(x), jnp.asarray(w)
    moving = (jnp.abs(delta0) > 1e-300) & (tau > 0)
    sign = jnp.where(delta0 < 0, -1.0, 1.0)
    d0 = jnp.where(moving, delta0, sign)
    tau = jnp.where(moving, tau, 0.0)
    a = jnp.asarray(a) * jnp.ones_like(d0)

    def residual(s, d0, tau, a):  # T(s) - tau: Gauss-Legendre on [delta, delta0] (leading axes broadcast)
        lo = sign * jnp.exp(s)
        half = 0.5 * (d0 - lo)
        u = (0.5 * (d0 + lo))[..., None] + half[..., None] * x
        return jnp.log(jnp.abs(d0)) - s + half * jnp.sum(w * _excess_integrand(u, a[..., None]), axis=-1) - tau

    def slope(s, a):  # dT/ds
        delta = sign * jnp.exp(s)
        return -jnp.exp(delta) / (1.0 + a * delta) ** 2

    c0, ct, ca = (jax.lax.stop_gradient(v) for v in (d0, tau, a))
    s0 = jnp.log(jnp.abs(c0))
    tangent = s0 - ct * (1.0 + ca * c0) ** 2 * jnp.exp(-c0)
    # the late-time asymptote's root, s0 + int_0^delta0 g - tau = residual at s -> -inf, minus that s
    asymptote = residual(jnp.full_like(s0, -700.0), c0, ct, ca) - 700.0
    lo = jnp.where(c0 > 0, s0 - ct, tangent)
    hi = jnp.where(c0 > 0, jnp.minimum(tangent, asymptote), s0 - ct)

    def done(r):
        return jnp.abs(r) <= 1e-10 * (1.0 + ct)

    def newton(state):
        i, s, r, lo, hi = state
        lo = jnp.where(r > 0, s, lo)  # T decreases in s: T > tau means the root lies above s
        hi = jnp.where(r > 0, hi, s)
        delta = sign * jnp.exp(s)
        big = delta > 1.0
        s_newton = s - r / slope(s, ca)
        x_new = jnp.exp(jnp.minimum(delta, 700.0)) + r * (1.0 + ca * delta) ** 2 * delta  # dT/dx = -1/((1+ad)^2 d)
        s_x = jnp.log(jnp.log(jnp.where(x_new > 1.0, x_new, jnp.e)))
        cand = jnp.where(big, jnp.where(x_new > 1.0, s_x, lo - 1.0), s_newton)
        s = jnp.where((cand >= lo) & (cand <= hi), cand, 0.5 * (lo + hi))
        return i + 1, s, residual(s, c0, ct, ca), lo, hi

    # iterate until every root has converged (or NEWTON_STEPS): typically 4-8 steps
    s = jnp.where(c0 > 0, hi, lo)
    state = (0, s, residual(s, c0, ct, ca), lo, hi)
    _, s, r, _, _ = jax.lax.while_loop(lambda st: (st[0] < NEWTON_STEPS) & ~jnp.all(done(st[2])), newton, state)
    converged = done(r) & (jnp.abs(c0) <= DELTA_MAX)
    s = s - residual(s, d0, tau, a) / jax.lax.stop_gradient(slope(s, ca))
    return jnp.where(moving, sign * jnp.exp(s), delta0), converged | ~moving


def _check_paper_law(law: ChiLaw) -> None:
    if is_concrete(law.recovery_rate) and float(law.recovery_rate) != 0.0:
        raise ValueError("relaxed_chi solves the paper's law (ChiLaw.recovery_rate = 0); with a recovery term use "
                         f"averaged_history (got recovery_rate = {float(law.recovery_rate)!r} 1/s)")


def relaxed_chi(params: STZParams, cond: Condition, law: ChiLaw, plan: SeriesPlan) -> tuple[Array, Array]:
    """(chi, ok) at the plan's observations, each (n_obs,), from the closed-form averaged law (averaged_history,
    model "closed") solved exactly per level: with P ~ e^{-1/chi} / chi, delta = 1/chi - 1/chi_ss(f) obeys
    d delta/dt = -lambda_ss (1 + chi_ss delta)^2 e^-delta delta, lambda_ss = 1 / relaxation_time(f), whose time
    integral is ln(delta0 / delta) + a smooth integral (Gauss-Legendre, QUAD_NODES), inverted by a safeguarded
    Newton iteration (NEWTON_STEPS, `_relax`). A lax.scan over the levels carries chi from one to the next; the
    observations are then independent. ok is False where the root was not found to its tolerance (at that
    observation or in a level before it): far from the paper's values, |delta0| >~ 10. Traceable and
    differentiable in every input (the calibration's path). The paper's law only (recovery_rate 0: ValueError
    when concrete and nonzero). chi0 at the first row."""
    _check_paper_law(law)
    k_rate = rate_constant(params, cond, law)
    f_lv = jnp.asarray(plan.level_f)
    chi_ss = cf.chi(params, cond, f_lv)
    lam = k_rate * plastic_power(params, cond, chi_ss, f_lv) / chi_ss  # 1/s, 0 without drive

    def level(carry, xs):
        chi, ok = carry
        ss, lam_k, hold = xs
        d_end, conv = _relax(1.0 / chi - 1.0 / ss, lam_k * hold, ss)
        return (1.0 / (1.0 / ss + d_end), ok & conv), (chi, ok)

    start = (cf.chi(params, cond, 0.0), jnp.asarray(True))
    _, (chi_start, ok_start) = jax.lax.scan(level, start, (chi_ss, lam, jnp.asarray(plan.level_hold)))
    k = jnp.asarray(plan.obs_level)
    ss = chi_ss[k]
    delta, conv = _relax(1.0 / chi_start[k] - 1.0 / ss, lam[k] * jnp.asarray(plan.obs_elapsed), ss)
    return 1.0 / (1.0 / ss + delta), conv & ok_start[k]


def series_dV_rel(params: STZParams, cond: Condition, law: ChiLaw, plan: SeriesPlan) -> tuple[Array, Array]:
    """(dV/V, ok) at the plan's observations, each (n_obs,): dV/V = V(t)/V(f -> 0) - 1 with chi from relaxed_chi
    (ok: its convergence flag) and m_hat linear at (chi(t), f_hat(t)) (the closed form; MODEL.md section 8)."""
    chi, ok = relaxed_chi(params, cond, law, plan)
    return volume_change(params, cond, chi, m_hat_at(params, cond, chi, jnp.asarray(plan.obs_f))), ok


__all__ = ["relaxed_chi", "series_dV_rel", "series_drive"]
