"""Driven STZ element in diffrax: periodic steady state by half-period shooting, and the plain
long transient as the reference; result flags (never a silent NaN); the hysteresis loop.

Public API
----------
steady_state(params, cond, f, *, model, drive, config=SolverConfig(), **options) -> SteadyState
    (jit-compiled, vmappable, differentiable w.r.t. params and cond leaves; options are SolverConfig
    fields, e.g. rtol=1e-8, method="transient")
check_result(ss) -> None     raises SolveError naming each failed (wave, p, f, alpha/w) and why
loop(params, cond, f, *, model, drive, n=256) -> (t, s, gamma, m) over one steady period
default_solver(regime), default_controller(regime, rtol, atol), resolve_config(config): the solver
    defaults, in one place. The orbit engine itself (shooting, transient) is stzjax.orbit; the result
    codes are stzjax.results.

Periodic steady state (method="shooting", stzjax.orbit.shoot)
-----------------------------------------------------------
Every element vector field is odd under (tau -> tau + 1/2, y -> -y) (element.py), so the steady state
is the root of the half-period residual r(y0) = Phi_{1/2}(y0) + y0 over the dynamic states only
(1 unknown stress-driven, 2 strain-driven, 4 for the resonator). Newton on r, started from the
closed-form linear steady state; each iteration is ONE plain diffrax solve of the state together with
its variational equations (J = dr/dy0 exact, no forward-mode through the solver), at the loose
newton_rtol (inexact Newton; gradient-stopped). Then one accurate (rtol) differentiable half-period
solve from the Newton root y* gives r(y*, theta), J and the sensitivities D of the outputs; the start
state is y0 = y* + dy, dy = -J^{-1} r(y*, theta), and every output is linearized, out + D dy. In value
this is one more exact Newton correction (|dy| ~ 1e-8 -> error ~1e-16); in derivative it is exactly
the implicit-function theorem, -D J^{-1} dr/dtheta. Works with reverse mode (default
RecursiveCheckpointAdjoint) or forward mode (adjoint=diffrax.ForwardMode()).
m_hat: the time of the maximum of m is located from the last Newton iterate's samples (cubic Hermite
on 2 n_grid samples per period), the accurate solve steps exactly to it (ClipStepSizeController), and
the local vertex u - u'^2 / (2 u'') is taken from the vector field there (envelope theorem: exact
value to O(dt^3) and exact gradient to O(dt^2)). Full-period Fourier projections are twice the
half-period ones. Cost: about 1 + (Newton iterations, 1-3) x 1/3 half-period solves of work.

Plain transient (method="transient", the reference, stzjax.orbit.transient)
-------------------------------------------------------------------------
From m = 0 (and s = 0) for n_transient_periods (default ceil(30 w / (2 pi alpha)) in [4, 4000], an
e^-30 decay of the m mode), then one period with the projections. Caveat, strain drive + nonlinear:
the linearized element conserves the mean stress offset (s + const * m); only the factor (1 - m s / s0)
relaxes it, a slow mode of ~1e-2 .. 4e-3 per period at f = 1e-4. The plain transient then needs
hundreds to thousands of periods to reach 1e-8 (pass n_transient_periods); shooting is unaffected.

Failure is visible
------------------
Every diffrax solve runs with throw=False; its result (max_steps, other solver failure), a Newton
failure (no convergence, or a final orbit that is not periodic to 1e-6) and any non-finite state are
turned into `SteadyState.result` (0 ok). Failed solves return finite placeholders (modulus ratio 1,
zero loss, m_hat 0) -- never a NaN -- so one failure cannot poison a batched gradient. Use
check_result to raise.
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax import Array

from . import closed_form as cf
from .choices import check_choice
from .element import (
    M_INDEX,
    N_AUX,
    N_DYN,
    TWO_PI,
    amplitude,
    check_model_drive,
    element_args,
    initial_guess,
    stiffness_ratio,
    vector_field,
)
from .harmonics import dissipation_per_cycle, moduli_from_projections
from .orbit import SolverConfig, shoot, solve_segment, transient
from .params import Condition, STZParams
from .results import Result, SolveError, describe_result, first_failure

# ----------------------------------------------------------------------------- defaults
REGIMES = ("nonstiff", "stiff")
TRANSIENT_DECAY = 30.0  # integrate until exp(-2 pi (alpha / w) n) < exp(-30) ~ 1e-13


#: stiffness_ratio (alpha cosh(x_hat) / w) above which choose_regime picks the stiff solver.
#: benchmarks/work_precision.py: an explicit solver's steps grow ~ linearly with the ratio (Dopri8
#: ~2.5 steps per unit per period), Kvaerno5's stay accuracy-limited; at rtol 1e-10 they cost the
#: same near 1e3 (alpha/w = 300, f = 1e-4: ratio 1081), and Dopri8 would hit max_steps near 6e3.
STIFF_THRESHOLD = 1000.0


def default_solver(regime: str = "nonstiff"):
    """Default diffrax solver per regime (measured: benchmarks/work_precision.py).

    nonstiff (stiffness_ratio = alpha cosh(x_hat) / w below STIFF_THRESHOLD): Dopri8. stzjax
    evaluates the element in vmapped batches (scenes, calibration, fidelity), and a batch runs as
    many steps as its slowest member: there Dopri8's 2-4x fewer steps win (benchmarks/bench_element.py
    --solvers, batch of 64 at rtol 1e-10: Dopri8 0.72 ms/solve, Tsit5 1.02, Kvaerno5 38). For one
    unbatched solve Tsit5 is up to ~2x faster (benchmarks/work_precision.py: its step costs ~1/3 of a
    Dopri8 step on CPU); pass solver=diffrax.Tsit5() there.
    stiff: Kvaerno5 (L-stable ESDIRK) with an optimistix Chord root finder (tolerances from the
    step-size controller). diffrax's default VeryChord fails to converge on this element's state
    (three pure quadratures g, Qc, Qs beside u) and the step is rejected over and over: 10-60x more
    steps at the same accuracy. The step bound is in default_controller.
    """
    if check_choice("regime", regime, REGIMES) == "nonstiff":
        return dfx.Dopri8()
    return dfx.Kvaerno5(root_finder=dfx.with_stepsize_controller_tols(optx.Chord)())


def _is_concrete(tree) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def choose_regime(params: STZParams, cond: Condition, f, threshold: float = STIFF_THRESHOLD) -> str:
    """"stiff" if the largest element.stiffness_ratio over the (batched) inputs exceeds threshold,
    else "nonstiff". Needs concrete (not traced) inputs: call it outside jit / vmap."""
    if not _is_concrete((params, cond, f)):
        raise TypeError("choose_regime needs concrete inputs (it inspects the values); call it outside "
                        "jax.jit / jax.vmap and pass the solver it implies to steady_state")
    r = np.asarray(stiffness_ratio(params, cond, jnp.asarray(f, dtype=float)))
    return "stiff" if np.nanmax(r) > threshold else "nonstiff"


def choose_solver(params: STZParams, cond: Condition, f, rtol: float = None, atol: float = None):
    """(solver, controller) of the regime choose_regime(params, cond, f) selects, for SolverConfig's
    solver= / controller= fields (so a jitted or vmapped caller can decide once, outside)."""
    regime = choose_regime(params, cond, f)
    rtol = SolverConfig.rtol if rtol is None else rtol
    atol = SolverConfig.atol if atol is None else atol
    return default_solver(regime), default_controller(regime, rtol, atol)


def choose_config(params: STZParams, cond: Condition, f, config: SolverConfig | None = None) -> SolverConfig:
    """config with the solver and controller of choose_regime(params, cond, f) where both are unset
    (concrete inputs only: call it outside jax.jit / jax.vmap)."""
    config = SolverConfig() if config is None else config
    if config.solver is not None or config.controller is not None:
        return config
    solver, controller = choose_solver(params, cond, f, config.rtol, config.atol)
    return config.replace(solver=solver, controller=controller)


def default_controller(regime: str = "nonstiff", rtol: float = SolverConfig.rtol, atol: float = SolverConfig.atol):
    """PID controller (time unit: one drive period). Stiff: PI coefficients for ESDIRK and
    dtmax = 1/64 period (implicit solvers otherwise take steps whose dense output is ~100x worse
    than rtol, and can step over features of the period)."""
    if regime == "stiff":
        return dfx.PIDController(rtol=rtol, atol=atol, pcoeff=0.3, icoeff=0.4, dtmax=1.0 / 64)
    return dfx.PIDController(rtol=rtol, atol=atol)


_STAGES = {"Tsit5": 6, "Dopri5": 6, "Dopri8": 12, "Bosh3": 3, "Heun": 2, "Kvaerno3": 4, "Kvaerno4": 5,
           "Kvaerno5": 7, "KenCarp3": 4, "KenCarp4": 6, "KenCarp5": 8, "Euler": 1, "ImplicitEuler": 1}


def rhs_per_step(solver) -> int:
    """Nominal right-hand-side evaluations per attempted step (FSAL accounted; implicit solvers:
    one per stage, their inner Newton iterations not counted)."""
    return _STAGES.get(type(solver).__name__, 1)


def regime_of(solver) -> str:
    """"stiff" for an implicit diffrax solver, else "nonstiff"."""
    return "stiff" if isinstance(solver, dfx.AbstractImplicitSolver) else "nonstiff"


def resolve_config(config: SolverConfig) -> SolverConfig:
    """config with its unset solver (Dopri8: the nonstiff default) and controller (the default of the
    solver's regime at config's rtol/atol) filled in, ready for stzjax.orbit."""
    solver = default_solver("nonstiff") if config.solver is None else config.solver
    controller = config.controller
    if controller is None:
        controller = default_controller(regime_of(solver), config.rtol, config.atol)
    return config.replace(solver=solver, controller=controller)


def default_transient_periods(cond: Condition) -> Array:
    """Periods of plain transient for an e^-30 decay of the slowest mode, exp(-2 pi alpha / w n)."""
    n = jnp.ceil(TRANSIENT_DECAY / (TWO_PI * cond.alpha / cond.omega))
    return jax.lax.stop_gradient(jnp.clip(n, 4.0, 4000.0))


# ----------------------------------------------------------------------------- public API
class SteadyState(eqx.Module):
    """Observables of the periodic steady state (last period). All fields are arrays (vmappable).

    modulus_ratio: mu/mu0, same definition as closed_form.modulus_ratio (1 / (modulus0 J') for
        stress drive, |mu*|^2 / (modulus0 mu') for strain drive), first harmonic.
    storage, loss: mu'/modulus0 and mu''/modulus0 (first harmonic; stress drive: from 1/J*).
    tan_delta: loss / storage.
    m_hat: amplitude of m over the last period, (max - min) / 2.
    dissipation: loop area oint s dgamma per cycle, J/m^3 (>= 0).
    n_steps, n_rejected: attempted and rejected ODE steps over all solves (Newton iterations included).
    n_rhs: nominal right-hand-side evaluations (n_steps * rhs_per_step(solver)).
    result: 0 ok, else see describe_result. On failure the values are finite placeholders.
    f, p, is_p, alpha, omega: the inputs, so that check_result can say which point failed.
    """

    modulus_ratio: Array
    storage: Array
    loss: Array
    tan_delta: Array
    m_hat: Array
    dissipation: Array
    n_steps: Array
    n_rejected: Array
    n_rhs: Array
    result: Array
    f: Array
    p: Array
    is_p: Array
    alpha: Array
    omega: Array


def _steady_state_impl(params, cond, f, model: str, drive: str, config: SolverConfig) -> SteadyState:
    check_model_drive(model, drive)
    f = jnp.asarray(f, dtype=float)
    config = resolve_config(config)
    args = element_args(params, cond, f, model)
    vf = vector_field(model, drive)
    n_dyn, ext = N_DYN[drive], M_INDEX[drive]
    if config.method == "shooting":
        guess = initial_guess(params, cond, f, model, drive, args)
        out = shoot(vf, args, guess, N_AUX, ext, config)
        qc, qs = 2.0 * out.y_half[n_dyn + 1], 2.0 * out.y_half[n_dyn + 2]
    else:
        n_per = default_transient_periods(cond) if config.n_transient_periods is None else config.n_transient_periods
        y_init = jnp.zeros(n_dyn + N_AUX)
        out = transient(vf, args, y_init, n_per, N_AUX, ext, config)
        qc, qs = out.y_end[n_dyn + 1], out.y_end[n_dyn + 2]
    m_hat = args.m_scale * out.ext
    ratio, storage, loss, tan_delta = moduli_from_projections(qc, qs, drive)
    diss = dissipation_per_cycle(cond.modulus0, amplitude(f), qs)
    code = out.code
    vals = jnp.stack([ratio, storage, loss, tan_delta, m_hat, diss])
    code = jnp.where((code == Result.OK) & ~jnp.all(jnp.isfinite(vals)), Result.NONFINITE, code)
    ok = code == Result.OK
    placeholder = jnp.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    vals = jnp.where(ok, jnp.where(jnp.isfinite(vals), vals, 0.0), placeholder)
    steps, rej = out.stats[0], out.stats[1]
    bc = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), f.shape)  # noqa: E731
    return SteadyState(
        modulus_ratio=vals[0], storage=vals[1], loss=vals[2], tan_delta=vals[3], m_hat=vals[4],
        dissipation=vals[5], n_steps=steps, n_rejected=rej, n_rhs=steps * rhs_per_step(config.solver),
        result=code.astype(jnp.int32), f=f, p=bc(cond.p), is_p=bc(cond.is_p), alpha=bc(cond.alpha),
        omega=bc(cond.omega),
    )


def _check_float64(*trees) -> None:
    """Refuse float32 (or lower) work: the solves run at rtol ~1e-10, far below float32's 1e-7."""
    if not jax.config.jax_enable_x64:
        raise TypeError("stzjax needs float64: jax_enable_x64 is off (import stzjax before creating arrays, "
                        "or jax.config.update('jax_enable_x64', True)); float32 cannot meet rtol ~1e-10")
    for tree in trees:
        for x in jax.tree.leaves(tree):
            dt = getattr(x, "dtype", None)
            if dt is not None and jnp.issubdtype(dt, jnp.floating) and jnp.finfo(dt).bits < 64:
                raise TypeError(f"stzjax needs float64 inputs, got a {dt} array (shape {jnp.shape(x)}); "
                                "float32 cannot meet the solver tolerances (rtol ~1e-10): pass float64 arrays")


def steady_state(params: STZParams, cond: Condition, f, *, model: str = "nonlinear", drive: str = "stress",
                 config: SolverConfig | None = None, **options) -> SteadyState:
    """Periodic steady state of one element (scalar cond and f; jax.vmap for batches).

    model: "nonlinear" (Eqs. 4-5) or "linear" (linearized). drive: "stress" (s = modulus0 f sin wt;
    states m, gpl) or "strain" (gamma = f sin wt; states s, m, gpl).
    config: a stzjax.orbit.SolverConfig (method "shooting": periodic steady state, Newton on the
    half-period antisymmetry residual, implicit-function gradients; "transient": plain integration from
    m = 0 for n_transient_periods, default ceil(30 w / (2 pi alpha)) clipped to [4, 4000], then one
    period; solver, controller, tolerances, max steps, adjoint, Newton settings). options: SolverConfig
    fields applied on top of config (e.g. rtol=1e-8, solver=diffrax.Tsit5(), method="transient").

    Solver default (solver and controller both unset): with concrete inputs, choose_solver(params, cond,
    f, rtol, atol), i.e. Kvaerno5 + the stiff controller where stiffness_ratio > STIFF_THRESHOLD anywhere
    in the batch, else Dopri8 + PID(rtol, atol); under jax.jit / jax.vmap (traced inputs) the values
    cannot be inspected and the nonstiff default is used (it stays correct up to stiffness ~1e4, slower;
    beyond, it reports max_steps): call choose_config outside and pass it. float32 inputs (or
    jax_enable_x64 off) raise TypeError. chi = closed_form.chi(params, cond, f) is fixed during the solve.

    Compiled with eqx.filter_jit: Python floats are static, so pass f (and any swept value) as a jax
    array to avoid a recompile per value. Batches: jax.vmap(lambda c, f: steady_state(params, c, f)).
    Under vmap every element runs as many Newton iterations / steps as the slowest one: group
    conditions of similar stiffness (alpha cosh(x_hat) / w, element.stiffness_ratio) in one batch.
    """
    _check_float64(params, cond, f)
    config = SolverConfig.from_options(config, **options)
    if _is_concrete((params, cond, f)):
        config = choose_config(params, cond, f, config)
    return _steady_state_jit(params, cond, f, model=model, drive=drive, config=config)


@eqx.filter_jit
def _steady_state_jit(params, cond, f, *, model, drive, config) -> SteadyState:
    return _steady_state_impl(params, cond, f, model, drive, config)


def check_result(ss: SteadyState) -> None:
    """Raise SolveError if any ss.result != 0, naming each failed point (wave, p, f, alpha/w) and why."""
    codes = np.atleast_1d(np.asarray(ss.result))
    if not np.any(codes != Result.OK):
        return
    flat = lambda x: np.broadcast_to(np.asarray(x), np.asarray(ss.result).shape).reshape(-1)  # noqa: E731
    f, p, is_p, a, w = (flat(v) for v in (ss.f, ss.p, ss.is_p, ss.alpha, ss.omega))
    codes = codes.reshape(-1)
    bad = np.nonzero(codes != Result.OK)[0]
    lines = []
    for i in bad[:20]:
        lines.append(f"  [{i}] wave={'P' if is_p[i] > 0.5 else 'S'} p={p[i] / 1e6:.6g} MPa f={f[i]:.6g} "
                     f"alpha/w={a[i] / w[i]:.6g}: code {codes[i]}: {describe_result(codes[i])}")
    if len(bad) > 20:
        lines.append(f"  ... and {len(bad) - 20} more")
    raise SolveError(f"{len(bad)} of {codes.size} steady-state solves failed:\n" + "\n".join(lines))


def _loop_impl(params, cond, f, model, drive, n, config: SolverConfig):
    check_model_drive(model, drive)
    f = jnp.asarray(f, dtype=float)
    config = resolve_config(config)
    args = element_args(params, cond, f, model)
    vf = vector_field(model, drive)
    n_dyn, ext = N_DYN[drive], M_INDEX[drive]
    guess = initial_guess(params, cond, f, model, drive, args)
    out = shoot(vf, args, guess, N_AUX, ext, config, dfx.RecursiveCheckpointAdjoint())
    g_half = out.y_half[n_dyn]
    # centre gpl so that gpl(t + T/2) = -gpl(t) (the plastic strain's constant is arbitrary)
    y0 = jnp.concatenate([out.y0, jnp.stack([-0.5 * g_half, 0.0, 0.0])])
    tau = jnp.linspace(0.0, 1.0, n)
    ys, _, code = solve_segment(vf, args, y0, 0.0, 1.0, tau, config, dfx.RecursiveCheckpointAdjoint())
    fa = amplitude(f)
    s_hat = cf.stress_amplitude(cond, fa)
    m = args.m_scale * ys[:, ext]
    g = ys[:, n_dyn]
    drive_wave = jnp.sin(TWO_PI * tau)
    if drive == "stress":
        s, gamma = s_hat * drive_wave, fa * (drive_wave + g)
    else:
        s, gamma = s_hat * ys[:, 0], fa * drive_wave
    t = tau * TWO_PI / cond.omega
    return t, s, gamma, m, first_failure(out.code, code).astype(jnp.int32)


def loop(params: STZParams, cond: Condition, f, *, model: str = "nonlinear", drive: str = "stress", n: int = 256,
         config: SolverConfig | None = None, with_result: bool = False, **options):
    """One steady period of the element: (t [s], s [Pa], gamma [-], m [-]), n points from t = 0 to
    t = 2 pi / w inclusive (a closed loop). gpl is centred (gpl(t + T/2) = -gpl(t)). config / options:
    as steady_state (method is always shooting). with_result=True appends the result code (0 ok)."""
    config = SolverConfig.from_options(config, **options)
    t, s, gamma, m, code = _loop_jit(params, cond, f, model=model, drive=drive, n=n, config=config)
    if with_result:
        return t, s, gamma, m, code
    return t, s, gamma, m


@eqx.filter_jit
def _loop_jit(params, cond, f, *, model, drive, n, config):
    return _loop_impl(params, cond, f, model, drive, n, config)


__all__ = [
    "STIFF_THRESHOLD", "SolverConfig", "SteadyState", "check_result", "choose_config", "choose_regime",
    "choose_solver", "default_controller", "default_solver", "default_transient_periods", "loop", "regime_of",
    "resolve_config", "rhs_per_step", "steady_state",
]

