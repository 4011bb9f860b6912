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

Modules, bottom to top: law (ChiLaw, the drive protocols, the law in closed form), factors (element factors per
drive level), averaged (the slow ODE, its analysis), resolved (the fully resolved reference), series (a measured
time series: the exact per-level solution). This package's namespace is what a user calls; the helpers stay in
their modules.
"""

from __future__ import annotations

from .law import (
    DEFAULT_F_REF,
    DEFAULT_LOG10_TAU_CHI,
    FIG1D_HOLD_S,
    FIG1D_LEVELS,
    RATE_SPREAD_MAX,
    SPREAD_NODES,
    ChiLaw,
    Drive,
    chi_rate,
    drive_at,
    drive_off,
    fig1d_staircase,
    make_drive,
    m_hat_at,
    plastic_power,
    relaxation_time,
    save_times,
    staircase,
    step,
    volume_change,
)
from .factors import (ElementFactors, element_factors, factors_at)
from .averaged import (History, averaged_history, check_history, log_slopes, observables_at, synthetic_series)
from .resolved import (ResolvedRun, resolved_history)
from .series import (
    HeldLevels,
    SeriesPlan,
    held_levels,
    region_chi,
    relaxed_chi,
    series_dV_rel,
    series_drive,
    series_plan,
)

__all__ = [
    "ChiLaw", "DEFAULT_F_REF", "DEFAULT_LOG10_TAU_CHI", "Drive", "ElementFactors", "FIG1D_HOLD_S", "FIG1D_LEVELS",
    "RATE_SPREAD_MAX", "SPREAD_NODES", "HeldLevels", "History", "ResolvedRun", "SeriesPlan", "averaged_history", "check_history", "chi_rate", "drive_at",
    "drive_off", "element_factors", "factors_at", "fig1d_staircase", "held_levels", "log_slopes", "m_hat_at",
    "observables_at", "make_drive", "plastic_power", "region_chi", "relaxation_time", "relaxed_chi", "resolved_history", "save_times", "series_dV_rel",
    "series_drive", "series_plan", "staircase", "step", "synthetic_series", "volume_change",
]
