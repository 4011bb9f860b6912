"""The chi(t) law's parameters (ChiLaw), drive protocols (Drive: staircase, step, drive off) and the law itself
in closed form: plastic power, rate, relaxation time, and the observables at a given chi (MODEL.md section 8)."""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .. import closed_form as cf
from ..data.series_plan import checked_drive
from ..params import Condition, STZParams
from ..solve import is_concrete

#: Default rate: tau_chi = 1e3 s at f_ref = 1e-5 (the paper's f_crit). The paper gives no number; with it the
#: relaxation time spans ~30 s (f = 3e-5) .. ~5e4 s (f = 2e-6) on the reconstruction's S condition at 0.141 MPa.
DEFAULT_LOG10_TAU_CHI = 3.0
DEFAULT_F_REF = 1e-5
#: Fig. 1(d)-like staircase: 10 rising levels (log-spaced), each held 1e3 s.
FIG1D_LEVELS = tuple(float(x) for x in np.geomspace(2e-6, 3e-5, 10))
FIG1D_HOLD_S = 1.0e3
#: Regions of a spread of time scales (ChiLaw.log10_rate_spread > 0): Gauss-Legendre nodes in log10 tau over the
#: spread, 8 a decade at the widest spread RATE_SPREAD_MAX (decades) the law takes: the region-averaged dV/V of a
#: staircase is then within 6e-5 of its span of 256 nodes' (24 nodes: 8e-3, 48: 5e-4; tests/test_rate_spread.py).
SPREAD_NODES = 64
RATE_SPREAD_MAX = 8.0



class ChiLaw(eqx.Module):
    """Rate parameters of the chi law (a PyTree: sample log10_tau_chi in log space).

    log10_tau_chi: log10 of tau_chi (s), the linear relaxation time of chi near chi_ss(f_ref) under a steady
        drive f_ref, at the simulated condition and with the closed-form plastic power.
    f_ref: reference drive amplitude f_hat (dimensionless, > 0).
    recovery_rate: r (1/s) of the optional recovery term -r (chi - chi0); 0 (default) is the paper's law.
    log10_rate_spread: W, decades (0 .. RATE_SPREAD_MAX): the pack's mesoscopic regions relax each by this law
        with its own time scale, log10 tau uniform over log10_tau_chi +- W/2 (a log-uniform spread of rates,
        MODEL.md section 8b); 0 (default): one time scale, the paper's law.
    """

    log10_tau_chi: Array | float = DEFAULT_LOG10_TAU_CHI
    f_ref: Array | float = DEFAULT_F_REF
    recovery_rate: Array | float = 0.0
    log10_rate_spread: Array | float = 0.0


class Drive(eqx.Module):
    """A piecewise-constant drive: levels[k] (f_hat, dimensionless) is held from times[k] (s) to times[k + 1];
    the last level to the end of the run. times: (n,) strictly increasing; times[0] is the start of the run."""

    times: Array
    levels: Array


def make_drive(times, levels) -> Drive:
    """A checked Drive (concrete inputs): times strictly increasing and finite, levels finite and >= 0."""
    t, f = checked_drive(times, levels)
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


def level_stress(params: STZParams, cond: Condition, f) -> Array:
    """s_hat, Pa, of a drive level of strain amplitude f (stzjax.choices.DEFAULT_DRIVE): the closed form's
    |mu*(chi(f))| f (closed_form.drive_stress), held while chi relaxes towards chi(f). A convention (MODEL.md
    section 8): the stress of a fixed strain moves with |mu*(chi)| by a few % within a level, and holding it keeps
    P ~ e^{-1/chi} / chi, which the exact per-level solution (relaxed_chi) needs; at chi = chi(f) every observable is
    the closed form's at the strain f."""
    return cf.drive_stress(params, cond, f)


def plastic_power(params: STZParams, cond: Condition, chi, f) -> Array:
    """<s dgpl/dt> over one steady period of the linear element at compactivity chi and strain amplitude f, W/m^3.

    With s = s_hat sin(w t), s_hat = level_stress(f), the loop area is pi s_hat^2 J'' per period
    (J* = 1/mu*, e^{-i w t}: J'' > 0), and J'' = w alpha kappa(chi) / (modulus0 (alpha^2 + w^2)) for the Zener
    element, so P = w^2 alpha kappa(chi) s_hat^2 / (2 modulus0 (alpha^2 + w^2))."""
    a, w = cond.alpha, cond.omega
    s_hat = level_stress(params, cond, f)
    return 0.5 * w**2 * a * cf.kappa_of_chi(params, cond, chi) * s_hat**2 / (cond.modulus0 * (a**2 + w**2))


def rate_constant(params: STZParams, cond: Condition, law: ChiLaw) -> Array:
    """K = 1 / (c0 s0) = chi_ss(f_ref) / (tau_chi P(chi_ss(f_ref), f_ref)), m^3/J."""
    chi_ref = cf.chi(params, cond, law.f_ref)
    return chi_ref / (10.0 ** jnp.asarray(law.log10_tau_chi) * plastic_power(params, cond, chi_ref, law.f_ref))


def region_count(law: ChiLaw) -> int:
    """Regions the law is evaluated on: 1 where the spread is a concrete 0 (the single-rate law, exactly),
    SPREAD_NODES otherwise (a traced spread included: the calibration samples it)."""
    w = law.log10_rate_spread
    if is_concrete(w):
        w = float(w)
        if not (0.0 <= w <= RATE_SPREAD_MAX):
            raise ValueError(f"ChiLaw.log10_rate_spread must lie in [0, {RATE_SPREAD_MAX:g}] decades, got {w!r}")
        if w == 0.0:
            return 1
    return SPREAD_NODES


def region_laws(law: ChiLaw, n_regions: int) -> tuple[ChiLaw, Array]:
    """(laws, weights): the single-rate law of each region, stacked along a leading (n_regions,) axis (vmap over
    it), and the regions' volume fractions (n_regions,), summing to 1. Region i has log10 tau_i = log10_tau_chi +
    W u_i, u_i the Gauss-Legendre nodes on [-1/2, 1/2] and its weight the node's; n_regions = 1: the law itself
    (spread 0)."""
    if n_regions == 1:
        one = eqx.tree_at(lambda lw: lw.log10_rate_spread, law, jnp.zeros(()))
        return jax.tree.map(lambda x: jnp.asarray(x, dtype=float)[None], one), jnp.ones(1)
    u, w = np.polynomial.legendre.leggauss(n_regions)
    width = jnp.asarray(law.log10_rate_spread, dtype=float)
    log10_tau = jnp.asarray(law.log10_tau_chi, dtype=float) + 0.5 * width * jnp.asarray(u)
    n = jnp.ones(n_regions)
    laws = ChiLaw(log10_tau_chi=log10_tau, f_ref=jnp.asarray(law.f_ref, dtype=float) * n,
                  recovery_rate=jnp.asarray(law.recovery_rate, dtype=float) * n, log10_rate_spread=0.0 * n)
    return laws, jnp.asarray(0.5 * w)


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
    """Linear amplitude of m at compactivity chi and strain amplitude f: alpha Omega s_hat / (chi sqrt(alpha^2 + w^2)),
    s_hat = level_stress(f)."""
    a, w = cond.alpha, cond.omega
    s_hat = level_stress(params, cond, f)
    return a * cf.omega_stz(params, cond) * s_hat / (chi * jnp.sqrt(a**2 + w**2))


def volume_change(params: STZParams, cond: Condition, chi, m_hat) -> Array:
    """dV/V = V(chi, m_hat) / V(f -> 0) - 1 (Eq. 11), the reference the undriven steady pack (chi0, m_hat = 0),
    as closed_form.compaction_from_m_hat; ~ dh/h, negative for compaction."""
    ex = cf.volume_excess(params, chi, m_hat)
    ex0 = cf.volume_excess(params, cf.chi(params, cond, 0.0), 0.0)
    return (ex - ex0) / (1.0 + ex0)


__all__ = [
    "ChiLaw", "DEFAULT_F_REF", "DEFAULT_LOG10_TAU_CHI", "Drive", "FIG1D_HOLD_S", "FIG1D_LEVELS", "c0", "chi_rate",
    "drive_at", "drive_off", "fig1d_staircase", "m_hat_at", "make_drive", "modulus_ratio_at", "plastic_power",
    "level_stress", "region_count", "region_laws", "RATE_SPREAD_MAX", "SPREAD_NODES",
    "rate_constant", "relaxation_time", "save_times", "softening_at", "staircase", "step", "volume_change",
]
