"""Compactivity dynamics chi(t) under a piecewise-constant drive f_hat(t), solved by averaging over the fast
drive cycle (MODEL.md section 8; beyond the paper, which holds chi at its stationary value chi(f_hat)).

The law (the paper's stated form, text after Eq. 6, with one rate parameter):

    dchi/dt = K P(chi, f) (1 - chi / chi_ss(f)) - r (chi - chi0),     K = 1 / (c0 s0),
    chi_ss(f) = closed_form.chi(params, cond, f)                       (Eq. 10 / S3, exactly)
    P(chi, f) = <s dgpl/dt> over one steady drive period, W/m^3        (plastic work rate)

K is set by `ChiLaw.log10_tau_chi`: tau_chi = chi_ss(f_ref) / (K P(chi_ss(f_ref), f_ref)) is the linear
relaxation time of chi at the reference drive f_ref at the condition being simulated (closed-form P), so
K = chi_ss(f_ref) / (tau_chi P_ref); c0 = 1 / (K s0) is the same number as a dimensionless material constant.
r = `ChiLaw.recovery_rate` (1/s, default 0: the paper's law) is an optional slow recovery toward chi0 when the
drive stops; with r = 0 and the drive off (P = 0) chi stays where it is.

Two time scales: a drive period is 2 pi / w ~ 0.2 ms, chi moves over seconds to hours. `averaged_history`
integrates the slow ODE for chi alone (diffrax, Kvaerno5: with the default rate the relaxation rate spans
2e-5 1/s at f = 2e-6 to ~1 1/s at f = 1e-4), with P, mu/mu0 and m_hat of the periodic steady state at the current (chi, f): the closed form
(model "closed"), or the driven element (models "linear", "nonlinear", and "auto" = the fidelity rule per drive
level), tabulated once per level as Chebyshev series in chi of element / closed-form factors (`element_factors`).
`resolved_history` is the reference the averaging is proven against: the fast element (m) coupled to chi, every
cycle integrated, for rates where chi settles in ~100-1000 cycles (tests/test_chi_dynamics.py,
benchmarks/chi_dynamics.py).

Drive protocols (`Drive`: start times and held levels, piecewise constant): `staircase` (Fig. 1(d)), `step`,
`drive_off`; the solvers step to just before and just after every change of level (diffrax
ClipStepSizeController jump_ts), so no step of drive is stepped over. Every solve runs with throw=False; a failure is a stzjax.results.Result code in
`History.result` with finite placeholders, never a silent NaN (`check_history` raises).
"""

from __future__ import annotations

import functools

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import closed_form as cf
from .choices import MODELS, check_choice
from .element import TWO_PI, stz_rates
from .fidelity import DEFAULT_TOL
from .forward import Forward, make_forward
from .orbit import SolverConfig, result_from_diffrax
from .params import Condition, STZParams
from .results import Result, check_result_codes, first_failure
from .solve import choose_config, is_concrete, steady_state

#: Default rate: tau_chi = 1e3 s at f_ref = 1e-5 (the paper's f_crit). The paper gives no number; with it the
#: relaxation time spans ~30 s (f = 3e-5) .. ~5e4 s (f = 2e-6) on the reconstruction's S condition at 0.141 MPa.
DEFAULT_LOG10_TAU_CHI = 3.0
DEFAULT_F_REF = 1e-5
#: Fig. 1(d)-like staircase: 10 rising levels (log-spaced), each held 1e3 s.
FIG1D_LEVELS = tuple(float(x) for x in np.geomspace(2e-6, 3e-5, 10))
FIG1D_HOLD_S = 1.0e3
#: Default tolerances of the fidelity rule (model "auto"): fidelity.DEFAULT_TOL, as `stzjax predict`.
AUTO_TOL = DEFAULT_TOL
N_FACTORS = 3  # P, mu/mu0, m_hat


# ----------------------------------------------------------------------------- parameters and protocols
class ChiLaw(eqx.Module):
    """Rate parameters of the chi law (a PyTree: sample log10_tau_chi in log space).

    log10_tau_chi: log10 of tau_chi (s), the linear relaxation time of chi near chi_ss(f_ref) under a steady
        drive f_ref, at the simulated condition and with the closed-form plastic power.
    f_ref: reference drive amplitude f_hat (dimensionless, > 0).
    recovery_rate: r (1/s) of the optional recovery term -r (chi - chi0); 0 (default) is the paper's law.
    """

    log10_tau_chi: Array | float = DEFAULT_LOG10_TAU_CHI
    f_ref: Array | float = DEFAULT_F_REF
    recovery_rate: Array | float = 0.0


class Drive(eqx.Module):
    """A piecewise-constant drive: levels[k] (f_hat, dimensionless) is held from times[k] (s) to times[k + 1];
    the last level to the end of the run. times: (n,) strictly increasing; times[0] is the start of the run."""

    times: Array
    levels: Array


def make_drive(times, levels) -> Drive:
    """A checked Drive (concrete inputs): times strictly increasing and finite, levels finite and >= 0."""
    t = np.atleast_1d(np.asarray(times, dtype=float))
    f = np.atleast_1d(np.asarray(levels, dtype=float))
    if t.shape != f.shape or t.ndim != 1:
        raise ValueError(f"times and levels must be 1-d of one length, got {t.shape} and {f.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError(f"drive times must be finite and strictly increasing, got {t.tolist()}")
    if not (np.all(np.isfinite(f)) and np.all(f >= 0)):
        raise ValueError(f"drive levels must be finite and >= 0, got {f.tolist()}")
    return Drive(times=jnp.asarray(t), levels=jnp.asarray(f))


def staircase(levels, hold_s: float, t_start: float = 0.0) -> Drive:
    """Fig. 1(d): levels[k] held for hold_s seconds each, from t_start."""
    n = len(np.atleast_1d(levels))
    return make_drive(t_start + hold_s * np.arange(n), levels)


def step(f_before: float, f_after: float, t_step: float, t_start: float = 0.0) -> Drive:
    """A single step: f_before from t_start, f_after from t_step (s)."""
    return make_drive([t_start, t_step], [f_before, f_after])


def drive_off(f_hat: float, t_off: float, t_start: float = 0.0) -> Drive:
    """Drive f_hat from t_start, switched off (f = 0) at t_off (s)."""
    return step(f_hat, 0.0, t_off, t_start)


def fig1d_staircase() -> Drive:
    """The default staircase: FIG1D_LEVELS, each held FIG1D_HOLD_S (10 steps over 1e4 s)."""
    return staircase(FIG1D_LEVELS, FIG1D_HOLD_S)


def level_index(drive: Drive, t) -> Array:
    """Index k of the level held at time t (k = 0 before times[1]); a jump time belongs to the new level."""
    k = jnp.searchsorted(drive.times, t, side="right") - 1
    return jnp.clip(k, 0, drive.times.shape[0] - 1)


def drive_at(drive: Drive, t) -> Array:
    """f_hat(t) of the drive."""
    return drive.levels[level_index(drive, t)]


def save_times(drive: Drive, t_end: float, n_per_step: int = 64, first_s: float = 1e-3) -> np.ndarray:
    """Save times for a history: after each change of level, n_per_step log-spaced times from first_s after it
    to the next change (or t_end), plus the start and t_end; sorted, unique, concrete (s)."""
    t = np.asarray(drive.times, dtype=float)
    ends = np.append(t[1:], t_end)
    out = [t[:1], [t_end]]
    for t0, t1 in zip(t, ends):
        if t1 > t0 + first_s:
            out.append(t0 + np.geomspace(first_s, t1 - t0, n_per_step))
    ts = np.unique(np.concatenate(out))
    return ts[(ts >= t[0]) & (ts <= t_end)]


# ----------------------------------------------------------------------------- the law (closed form)
def plastic_power(params: STZParams, cond: Condition, chi, f) -> Array:
    """<s dgpl/dt> over one steady period of the linear stress-driven element at compactivity chi, W/m^3.

    With s = s_hat sin(w t), the loop area is pi s_hat^2 J'' per period (J* = 1/mu*, e^{-i w t}: J'' > 0), and
    J'' = w alpha kappa(chi) / (modulus0 (alpha^2 + w^2)) for the Zener element, so
    P = w^2 alpha kappa(chi) s_hat^2 / (2 modulus0 (alpha^2 + w^2))."""
    a, w = cond.alpha, cond.omega
    s_hat = cf.stress_amplitude(cond, f)
    return 0.5 * w**2 * a * cf.kappa_of_chi(params, cond, chi) * s_hat**2 / (cond.modulus0 * (a**2 + w**2))


def rate_constant(params: STZParams, cond: Condition, law: ChiLaw) -> Array:
    """K = 1 / (c0 s0) = chi_ss(f_ref) / (tau_chi P(chi_ss(f_ref), f_ref)), m^3/J."""
    chi_ref = cf.chi(params, cond, law.f_ref)
    return chi_ref / (10.0 ** jnp.asarray(law.log10_tau_chi) * plastic_power(params, cond, chi_ref, law.f_ref))


def c0(params: STZParams, cond: Condition, law: ChiLaw) -> Array:
    """The law's rate as the dimensionless constant c0 = 1 / (K s0), s0 = s0_over_p p (MODEL.md section 2)."""
    return 1.0 / (rate_constant(params, cond, law) * params.s0_over_p * cond.p)


def chi_rate(params: STZParams, cond: Condition, law: ChiLaw, chi, f, power) -> Array:
    """dchi/dt (1/s) = K power (1 - chi / chi_ss(f)) - r (chi - chi0), for a plastic power (W/m^3): the cycle
    average P in the averaged ODE, the instantaneous s dgpl/dt in the resolved one."""
    relax = rate_constant(params, cond, law) * power * (1.0 - chi / cf.chi(params, cond, f))
    return relax - law.recovery_rate * (chi - cf.chi(params, cond, 0.0))


def relaxation_time(params: STZParams, cond: Condition, law: ChiLaw, f) -> Array:
    """Linear relaxation time (s) of chi near chi_ss(f) under a steady drive f (closed form, recovery off);
    = tau_chi at f = f_ref; inf at f = 0."""
    chi_ss = cf.chi(params, cond, f)
    return chi_ss / (rate_constant(params, cond, law) * plastic_power(params, cond, chi_ss, f))


def modulus_ratio_at(params: STZParams, cond: Condition, chi) -> Array:
    """mu / mu0 of Eq. 8 at compactivity chi: (alpha^2 + w^2) / (alpha beta(chi) + w^2)."""
    a, w = cond.alpha, cond.omega
    return (a**2 + w**2) / (a**2 * (1.0 + cf.kappa_of_chi(params, cond, chi)) + w**2)


def softening_at(params: STZParams, cond: Condition, chi) -> Array:
    """mu(chi) / mu(f -> 0) - 1, written without the 1 - 1 cancellation (as closed_form.softening)."""
    a, w = cond.alpha, cond.omega
    k0 = cf.kappa(params, cond, 0.0)
    k = cf.kappa_of_chi(params, cond, chi)
    return a**2 * (k0 - k) / (a**2 * (1.0 + k) + w**2)


def m_hat_at(params: STZParams, cond: Condition, chi, f) -> Array:
    """Linear amplitude of m at compactivity chi and drive f: alpha Omega s_hat / (chi sqrt(alpha^2 + w^2))."""
    a, w = cond.alpha, cond.omega
    return a * cf.omega_stz(params, cond) * cf.stress_amplitude(cond, f) / (chi * jnp.sqrt(a**2 + w**2))


def volume_change(params: STZParams, cond: Condition, chi, m_hat) -> Array:
    """dV/V = V(chi, m_hat) / V(f -> 0) - 1 (Eq. 11), the reference the undriven steady pack (chi0, m_hat = 0),
    as closed_form.compaction_from_m_hat; ~ dh/h, negative for compaction."""
    ex = cf.volume_excess(params, chi, m_hat)
    ex0 = cf.volume_excess(params, cf.chi(params, cond, 0.0), 0.0)
    return (ex - ex0) / (1.0 + ex0)


# ----------------------------------------------------------------------------- element factors per level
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
    return _factors_jit(model, int(n_nodes), config, tol_key)(params, cond, drive, chi_init)


@functools.cache
def _factors_jit(model, n_nodes, config, tol_key):
    tol = dict(tol_key) if isinstance(tol_key, tuple) else tol_key
    return jax.jit(functools.partial(_factors_impl, model=model, n_nodes=n_nodes, config=config, tol=tol))


def _factors_impl(params, cond, drive, chi_init, model, n_nodes, config, tol):
    lo, hi = chi_bounds(params, cond, drive, chi_init)
    j = jnp.arange(n_nodes)
    chi_nodes = 0.5 * (lo + hi) + 0.5 * (hi - lo) * jnp.cos(jnp.pi * (j + 0.5) / n_nodes)
    on = drive.levels > 0
    # levels without drive are solved at f_ref (any positive drive: their factors are replaced by 1 below)
    f_eval = jnp.where(on, drive.levels, DEFAULT_F_REF)
    el_model = make_forward(model).model_of_element

    def one(chi, f):
        ss = steady_state(with_chi(params, chi), cond, f, model=el_model, drive="stress", config=config)
        p_el = ss.dissipation * cond.omega / TWO_PI
        vals = jnp.stack([p_el / plastic_power(params, cond, chi, f),
                          ss.modulus_ratio / modulus_ratio_at(params, cond, chi),
                          ss.m_hat / m_hat_at(params, cond, chi, f)])
        return vals, ss.result

    chi_g, f_g = jnp.meshgrid(chi_nodes, f_eval)  # (n_levels, n_nodes)
    vals, codes = jax.vmap(jax.vmap(one))(chi_g, f_g)  # (n_levels, n_nodes, 3), (n_levels, n_nodes)
    use = on & make_forward(model).element_mask(params, cond, drive.levels, tol=tol)
    # Chebyshev coefficients from the values at the first-kind nodes (a discrete cosine transform)
    dct = jnp.cos(jnp.pi * jnp.outer(j, j + 0.5) / n_nodes) * (2.0 / n_nodes)
    coef = jnp.einsum("kj,ljf->lkf", dct, vals).at[:, 0].multiply(0.5)
    flat = jnp.where(use[:, None], codes, Result.OK).reshape(-1)
    code = jnp.where(jnp.any(flat != Result.OK), flat[jnp.argmax(flat != Result.OK)], Result.OK)  # the first failure
    ones = jnp.zeros_like(coef).at[:, 0].set(1.0)
    coef = jnp.where(use[:, None, None] & (code == Result.OK), coef, ones)
    return ElementFactors(coef=coef, chi_lo=lo, chi_hi=hi, result=jnp.asarray(code, dtype=jnp.int32))


# ----------------------------------------------------------------------------- averaged slow ODE
class History(eqx.Module):
    """chi(t) and the observables along it, at the save times (all (n,) arrays).

    t: s. f_hat: drive at t. chi: compactivity. modulus_ratio: mu/mu0 (Eq. 8 at chi(t)). softening:
    mu(t)/mu(f -> 0) - 1. m_hat: amplitude of m. V_over_V0: V/V0 of Eq. 11 (V0 the bare grain volume).
    dV_rel: V(t)/V(f -> 0) - 1 (~ dh/h, negative for compaction). L: pack height (m). n_steps: accepted + rejected steps of the solve. result: 0 ok, else a
    stzjax.results.Result code (then the values are finite placeholders)."""

    t: Array
    f_hat: Array
    chi: Array
    modulus_ratio: Array
    softening: Array
    m_hat: Array
    V_over_V0: Array
    dV_rel: Array
    L: Array
    n_steps: Array
    result: Array

    @property
    def thickness_change(self) -> Array:
        """dh = L dV/V, m (negative: the pack got thinner)."""
        return self.L * self.dV_rel


def default_slow_solver():
    """Kvaerno5 (L-stable): chi's relaxation rate reaches ~1/s at the top of a staircase held for 1e3 s."""
    return dfx.Kvaerno5()


def observables_at(params: STZParams, cond: Condition, factors: ElementFactors, drive: Drive, t, chi):
    """(f_hat, mu/mu0, softening, m_hat, dV_rel) at one time t and compactivity chi."""
    k = level_index(drive, t)
    f = drive.levels[k]
    fac = factors_at(factors, k, chi)
    ratio = fac[1] * modulus_ratio_at(params, cond, chi)
    soft_c = softening_at(params, cond, chi)
    soft = soft_c + (fac[1] - 1.0) * (1.0 + soft_c)  # = ratio / ratio(f -> 0) - 1, no cancellation at fac = 1
    m_hat = fac[2] * m_hat_at(params, cond, chi, f)
    return f, ratio, soft, m_hat, volume_change(params, cond, chi, m_hat)


def _averaged_impl(params, cond, law, drive, t_save, chi_init, factors, rtol, atol, solver, max_steps):
    def rhs(t, chi, args):
        k = level_index(drive, t)
        f = drive.levels[k]
        power = factors_at(factors, k, chi)[0] * plastic_power(params, cond, chi, f)
        return chi_rate(params, cond, law, chi, f, power)

    ctrl = dfx.PIDController(rtol=rtol, atol=atol)
    if drive.times.shape[0] > 1:
        # step to just before and just after every change of level: no step of drive is stepped over, and the
        # right-hand side is never evaluated across a discontinuity
        ctrl = dfx.ClipStepSizeController(ctrl, jump_ts=drive.times[1:])
    sol = dfx.diffeqsolve(dfx.ODETerm(rhs), solver, drive.times[0], t_save[-1], None, chi_init, None,
                          saveat=dfx.SaveAt(ts=t_save), stepsize_controller=ctrl, max_steps=max_steps, throw=False)
    chi = sol.ys
    code = result_from_diffrax(sol.result)
    finite = jnp.isfinite(chi)
    code = jnp.where((code == Result.OK) & ~jnp.all(finite), Result.NONFINITE, code)
    code = first_failure(factors.result, code)
    chi = jnp.where(finite & (code == Result.OK), chi, chi_init)  # unreached save slots are inf in diffrax
    f, ratio, soft, m_hat, dv = jax.vmap(lambda t, c: observables_at(params, cond, factors, drive, t, c))(t_save, chi)
    v_v0 = 1.0 + cf.volume_excess(params, chi, m_hat)
    steps = (sol.stats["num_steps"]).astype(jnp.int32)
    return History(t=t_save, f_hat=f, chi=chi, modulus_ratio=ratio, softening=soft, m_hat=m_hat, V_over_V0=v_v0, dV_rel=dv,
                   L=jnp.asarray(cond.L, dtype=float), n_steps=steps, result=code.astype(jnp.int32))


@functools.cache
def _averaged_jit(solver, max_steps: int):
    return jax.jit(functools.partial(_averaged_impl, solver=solver, max_steps=max_steps))


def bucket(n: int, least: int) -> int:
    """The smallest power of two >= max(n, least)."""
    return 1 << int(np.ceil(np.log2(max(n, least))))


def bucketed(drive: Drive, t_save) -> tuple[Drive, Array]:
    """(drive, t_save) padded to power-of-two lengths (levels >= 4, save times >= 8), so that histories of similar
    size share one compiled solve: the drive gets levels f = 0 starting after the last save time (never reached),
    t_save repeats its last time (the caller drops the extra rows)."""
    n_lv, n = drive.levels.shape[0], t_save.shape[0]
    k_lv, k = bucket(n_lv, 4) - n_lv, bucket(n, 8) - n
    t_last = jnp.maximum(t_save[-1], drive.times[-1])
    times = jnp.concatenate([drive.times, t_last + 1.0 + jnp.arange(k_lv, dtype=float)])
    levels = jnp.concatenate([drive.levels, jnp.zeros(k_lv)])
    return Drive(times=times, levels=levels), jnp.concatenate([t_save, jnp.full(k, t_save[-1])])


def _check_times(drive: Drive, t_save) -> None:
    if not is_concrete((drive, t_save)):
        return
    t, ts = np.asarray(drive.times), np.asarray(t_save)
    if ts.ndim != 1 or ts.size == 0:
        raise ValueError(f"t_save must be a non-empty 1-d array of times (s), got shape {ts.shape}")
    if np.any(np.diff(ts) < 0) or ts[0] < t[0] or not np.all(np.isfinite(ts)):
        raise ValueError(f"t_save must be finite, non-decreasing and >= the drive's start {t[0]:g} s")


def averaged_history(params: STZParams, cond: Condition, drive: Drive, t_save, law: ChiLaw | None = None, *,
                     chi_init=None, model: str = "closed", factors: ElementFactors | None = None,
                     rtol: float = 1e-9, atol: float = 1e-13, solver=None, max_steps: int = 16_384) -> History:
    """chi(t) from the cycle-averaged law and the observables at t_save (s, (n,), >= drive.times[0]).

    cond: scalar Condition (stress drive s_hat = modulus0 f). law: ChiLaw (default ChiLaw()). chi_init: chi at
    drive.times[0] (default chi0 = chi(f -> 0): the pack at rest). model: "closed" (the closed form; traced
    inputs fine), "linear", "nonlinear" or "auto" (element factors, see element_factors; or pass `factors`).
    rtol / atol: the slow solve's PID tolerances on chi (~0.07). solver: a diffrax solver (default Kvaerno5).
    Compiled once per (solver, max_steps) and shape (n_levels and len(t_save) rounded up to powers of two by
    `bucketed`, n_nodes of the factors); params, cond, law, drive, t_save, chi_init and tolerances are traced (and
    differentiable with model "closed"). result != 0 (check_history) where the solve failed."""
    law = ChiLaw() if law is None else law
    _check_times(drive, t_save)
    t_save = jnp.asarray(t_save, dtype=float)
    chi_init = cf.chi(params, cond, 0.0) if chi_init is None else chi_init
    chi_init = jnp.asarray(chi_init, dtype=float)
    if factors is None:
        factors = element_factors(params, cond, drive, model, chi_init)
    solver = default_slow_solver() if solver is None else solver
    n, n_levels = t_save.shape[0], drive.levels.shape[0]
    drive_b, t_b = bucketed(drive, t_save)
    extra = drive_b.levels.shape[0] - n_levels
    ones = jnp.zeros((extra,) + factors.coef.shape[1:]).at[:, 0].set(1.0)
    factors_b = eqx.tree_at(lambda fa: fa.coef, factors, jnp.concatenate([factors.coef, ones]))
    hist = _averaged_jit(solver, int(max_steps))(params, cond, law, drive_b, t_b, chi_init, factors_b,
                                                 jnp.asarray(rtol, dtype=float), jnp.asarray(atol, dtype=float))
    return jax.tree.map(lambda x: x[:n] if jnp.ndim(x) else x, hist)


def check_history(history, where: str = "chi(t) solve") -> None:
    """Raise stzjax.results.SolveError if the history's solve failed (result != 0)."""
    check_result_codes(np.asarray(history.result), where)


# ----------------------------------------------------------------------------- resolved reference
class ResolvedRun(eqx.Module):
    """Fully resolved run at the save times: t (s), f_hat, chi, m (instantaneous), n_steps, result."""

    t: Array
    f_hat: Array
    chi: Array
    m: Array
    n_steps: Array
    result: Array


def _resolved_impl(params, cond, law, drive, t_save, chi_init, rtol, atol, model, max_steps):
    period = TWO_PI / cond.omega
    times_p = drive.times / period  # the fast solve's clock counts drive periods (states O(1) per unit time)
    drive_p = Drive(times=times_p, levels=drive.levels)
    c_k, _ = cf.wave_factors(cond)
    omega_stz = cf.omega_stz(params, cond)
    s0 = params.s0_over_p * cond.p
    a = cond.alpha
    # u = m / m_scale, m_scale the linear m amplitude at the strongest level and chi0 (the error control's scale)
    m_scale = jnp.maximum(jnp.max(m_hat_at(params, cond, cf.chi(params, cond, 0.0), drive.levels)), 1e-12)

    def rhs(tau, y, args):
        u, chi = y[0], y[1]
        f = drive_at(drive_p, tau)
        s = cf.stress_amplitude(cond, f) * jnp.sin(TWO_PI * tau)
        dm, h = stz_rates(model, omega_stz * s / chi, m_scale * u, s / s0)
        power = s * c_k * a * params.eps0 * jnp.exp(-1.0 / chi) * h  # instantaneous s dgpl/dt, W/m^3
        return period * jnp.stack([a * dm / m_scale, chi_rate(params, cond, law, chi, f, power)])

    ctrl = dfx.PIDController(rtol=rtol, atol=atol)
    if drive.times.shape[0] > 1:
        ctrl = dfx.ClipStepSizeController(ctrl, jump_ts=times_p[1:])
    y0 = jnp.stack([jnp.zeros_like(chi_init), chi_init])  # m = 0: the pack at rest before the drive
    # the save times in periods, clipped to [t0, t1] as computed here: diffrax refuses (with EQX_ON_ERROR=nan: inf
    # values) save times outside the interval, and a vectorized division may round differently from a scalar one
    ts_p = t_save / period
    ts_p = jnp.clip(ts_p, times_p[0], ts_p[-1])
    sol = dfx.diffeqsolve(dfx.ODETerm(rhs), dfx.Tsit5(), times_p[0], ts_p[-1], None, y0, None,
                          saveat=dfx.SaveAt(ts=ts_p), stepsize_controller=ctrl, max_steps=max_steps, throw=False)
    code = result_from_diffrax(sol.result)
    finite = jnp.all(jnp.isfinite(sol.ys))
    code = jnp.where((code == Result.OK) & ~finite, Result.NONFINITE, code)
    ys = jnp.where(jnp.isfinite(sol.ys) & (code == Result.OK), sol.ys, y0)
    return ResolvedRun(t=t_save, f_hat=jax.vmap(lambda t: drive_at(drive, t))(t_save), chi=ys[:, 1],
                       m=m_scale * ys[:, 0], n_steps=sol.stats["num_steps"].astype(jnp.int32),
                       result=code.astype(jnp.int32))


@functools.cache
def _resolved_jit(model: str, max_steps: int):
    return jax.jit(functools.partial(_resolved_impl, model=model, max_steps=max_steps))


def resolved_history(params: STZParams, cond: Condition, drive: Drive, t_save, law: ChiLaw | None = None, *,
                     chi_init=None, model: str = "linear", rtol: float = 1e-10, atol: float = 1e-12,
                     max_steps: int = 1 << 21) -> ResolvedRun:
    """The reference for the averaging: the stress-driven element (s = s_hat(f(t)) sin(w t)) coupled to chi,
    every drive period integrated (Tsit5; time in periods, state [m / m_scale, chi]), chi driven by the
    instantaneous s dgpl/dt. model: "linear" (compare with averaged model "closed") or "nonlinear" (with
    averaged "nonlinear"). Costs ~30 steps per period: meant for tau_chi of ~1e1 .. 1e3 periods, not lab time."""
    check_choice("resolved model", model, ("linear", "nonlinear"))
    law = ChiLaw() if law is None else law
    _check_times(drive, t_save)
    chi_init = cf.chi(params, cond, 0.0) if chi_init is None else chi_init
    t_save = jnp.asarray(t_save, dtype=float)
    drive_b, t_b = bucketed(drive, t_save)
    run = _resolved_jit(model, int(max_steps))(params, cond, law, drive_b, t_b, jnp.asarray(chi_init, dtype=float),
                                               jnp.asarray(rtol, dtype=float), jnp.asarray(atol, dtype=float))
    return jax.tree.map(lambda x: x[:t_save.shape[0]] if jnp.ndim(x) else x, run)


# ----------------------------------------------------------------------------- measured series (calibration)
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
    at t_s). t_s: (n,) s strictly increasing; f_hat: (n,) >= 0."""
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(f_hat, dtype=float)
    change = np.concatenate([[True], f[1:] != f[:-1]])
    return make_drive(t[change], f[change])


class SeriesPlan(eqx.Module):
    """A measured series as levels and observations (numpy arrays; `stack_plans` pads several to one shape).

    level_f: (n_levels,) drive of each level. level_hold: (n_levels,) s, time from its start to the next level's
    (the last: to the last row). obs_level: (n_obs,) level index of every observation, in row order. obs_elapsed:
    (n_obs,) s since the start of its level. obs_f: (n_obs,) drive in force at the observation."""

    level_f: np.ndarray
    level_hold: np.ndarray
    obs_level: np.ndarray
    obs_elapsed: np.ndarray
    obs_f: np.ndarray


def series_plan(t_s, f_hat) -> SeriesPlan:
    """SeriesPlan of a series whose rows are (t_s (n,) s, strictly increasing; f_hat (n,) >= 0); the pack is at
    rest (chi0) at the first row. Concrete numpy: built once per dataset, static under jit."""
    t = np.asarray(t_s, dtype=float)
    drive = series_drive(t, f_hat)
    starts = np.asarray(drive.times)
    level = np.searchsorted(starts, t, side="right") - 1
    return SeriesPlan(level_f=np.asarray(drive.levels), level_hold=np.diff(np.append(starts, t[-1])),
                      obs_level=level, obs_elapsed=t - starts[level], obs_f=np.asarray(f_hat, dtype=float))


def stack_plans(plans) -> SeriesPlan:
    """Several SeriesPlans as one with a leading series axis, padded to the longest: padding levels have no drive
    and no duration (chi does not move), padding observations repeat the series' last one (callers drop them)."""
    n_lv = max(p.level_f.shape[0] for p in plans)
    n_obs = max(p.obs_level.shape[0] for p in plans)

    def pad(x, n, value=None):
        return np.concatenate([x, np.full(n - x.shape[0], x[-1] if value is None else value, dtype=x.dtype)])

    return SeriesPlan(level_f=np.stack([pad(p.level_f, n_lv, 0.0) for p in plans]),
                      level_hold=np.stack([pad(p.level_hold, n_lv, 0.0) for p in plans]),
                      obs_level=np.stack([pad(p.obs_level, n_obs) for p in plans]),
                      obs_elapsed=np.stack([pad(p.obs_elapsed, n_obs) for p in plans]),
                      obs_f=np.stack([pad(p.obs_f, n_obs) for p in plans]))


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


# ----------------------------------------------------------------------------- analysis and synthetic data
def log_slopes(history: History, drive: Drive, window=(1.0, None), quantity: str = "thickness_change") -> np.ndarray:
    """Per level k: least-squares slope of `quantity` (a History field or property) against log10(t - t_k) over
    t - t_k in window (s; None: up to the next change of level), in the quantity's units per decade; NaN where
    fewer than 3 save times fall in the window."""
    t = np.asarray(history.t)
    y = np.asarray(getattr(history, quantity))
    starts = np.asarray(drive.times)
    ends = np.append(starts[1:], np.inf)
    out = np.full(starts.shape, np.nan)
    for k, (t0, t1) in enumerate(zip(starts, ends)):
        hi = t1 - t0 if window[1] is None else min(window[1], t1 - t0)
        dt = t - t0
        sel = (dt >= window[0]) & (dt <= hi) & (t < t1)
        if sel.sum() >= 3:
            out[k] = np.polyfit(np.log10(dt[sel]), y[sel], 1)[0]
    return out


def synthetic_series(params: STZParams, cond: Condition, drive: Drive, t_s, law: ChiLaw | None = None, *,
                     noise_sd: float = 0.0, seed: int = 0, model: str = "closed", chi_init=None) -> dict:
    """A synthetic measurement: {"t_s": (n,) s, "f_hat": (n,), "dV_rel": (n,)} of the averaged history at t_s,
    with N(0, noise_sd^2) noise on dV_rel (numpy default_rng(seed); noise_sd = 0: exact). Raises SolveError if
    the solve failed."""
    hist = averaged_history(params, cond, drive, t_s, law, chi_init=chi_init, model=model)
    check_history(hist, "synthetic chi(t) series")
    dv = np.asarray(hist.dV_rel, dtype=float)
    if noise_sd > 0:
        dv = dv + np.random.default_rng(seed).normal(0.0, noise_sd, dv.shape)
    return {"t_s": np.asarray(hist.t, dtype=float), "f_hat": np.asarray(hist.f_hat, dtype=float), "dV_rel": dv}


__all__ = [
    "AUTO_TOL",
    "DEFAULT_F_REF",
    "DEFAULT_LOG10_TAU_CHI",
    "FIG1D_HOLD_S",
    "FIG1D_LEVELS",
    "N_FACTORS",
    "ChiLaw",
    "Drive",
    "ElementFactors",
    "History",
    "DELTA_MAX",
    "NEWTON_STEPS",
    "QUAD_NODES",
    "ResolvedRun",
    "SeriesPlan",
    "averaged_history",
    "bucket",
    "bucketed",
    "c0",
    "chebyshev_value",
    "check_history",
    "chi_bounds",
    "chi_rate",
    "closed_factors",
    "default_slow_solver",
    "drive_at",
    "drive_off",
    "element_factors",
    "factors_at",
    "fig1d_staircase",
    "level_index",
    "log_slopes",
    "m_hat_at",
    "make_drive",
    "modulus_ratio_at",
    "observables_at",
    "plastic_power",
    "rate_constant",
    "relaxation_time",
    "resolved_history",
    "save_times",
    "relaxed_chi",
    "series_dV_rel",
    "series_drive",
    "series_plan",
    "softening_at",
    "stack_plans",
    "staircase",
    "step",
    "synthetic_series",
    "volume_change",
    "with_chi",
]
