"""Driven STZ element in diffrax: periodic steady state by half-period shooting, and the plain
long transient as the reference; result flags (never a silent NaN); the hysteresis loop.

Public API
----------
steady_state(params, cond, f, *, model, drive, method, ...) -> SteadyState   (jit-compiled, vmappable,
    differentiable w.r.t. params and cond leaves)
check_result(ss) -> None     raises SolveError naming each failed (wave, p, f, alpha/w) and why
describe_result(code) -> str
loop(params, cond, f, *, model, drive, n=256) -> (t, s, gamma, m) over one steady period
default_solver(regime), default_controller(regime, rtol, atol): the solver defaults, in one place.

Periodic steady state (method="shooting")
-----------------------------------------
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

Plain transient (method="transient", the reference)
---------------------------------------------------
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
from .harmonics import (dissipation_per_cycle, moduli_from_projections, observable, periodic_argmax, rate_along_flow,
                        vertex_value)
from .params import Condition, STZParams

# ----------------------------------------------------------------------------- result codes
RESULT_OK = 0
RESULT_MAX_STEPS = 1
RESULT_SOLVER_FAILED = 2
RESULT_ROOT_FAILED = 3
RESULT_NONFINITE = 4
RESULT_OUTSIDE_TABLE = 5

_MESSAGES = {
    RESULT_OK: "ok",
    RESULT_MAX_STEPS: "the ODE solve reached max_steps before the end of the interval "
    "(increase max_steps, or use default_solver('stiff') when alpha cosh(x_hat) / w is large)",
    RESULT_SOLVER_FAILED: "the ODE solver failed (minimum step size, or an implicit stage did not converge)",
    RESULT_ROOT_FAILED: "the periodic-orbit Newton solve did not converge (or the final orbit is not "
    "periodic to 1e-6); try method='transient'",
    RESULT_NONFINITE: "a non-finite (NaN or inf) state or Jacobian appeared",
    RESULT_OUTSIDE_TABLE: "the point lies outside the element table's domain (stzjax.element_table: "
    "alpha/w >= 1e-2, x_hat <= 14, s_hat / s0 <= 0.75); use the direct element solve",
}


def describe_result(code) -> str:
    """Human-readable meaning of a SteadyState.result code."""
    c = int(np.asarray(code))
    return _MESSAGES.get(c, f"unknown result code {c}")


class SolveError(RuntimeError):
    """A steady-state solve failed; the message names each failed condition and the reason."""


def check_result_codes(codes, where: str) -> None:
    """Raise SolveError with the solver's messages if any result code is not 0 (for callers that must never
    plot or use a placeholder value, e.g. the scenes). `where` names the computation."""
    codes = np.asarray(codes)
    bad = codes != RESULT_OK
    if np.any(bad):
        raise SolveError(f"{where}: {int(bad.sum())} solves failed: "
                         + "; ".join(describe_result(c) for c in sorted(set(codes[bad].tolist()))))


# ----------------------------------------------------------------------------- defaults
DEFAULT_RTOL = 1e-10
DEFAULT_ATOL = 1e-12
DEFAULT_MAX_STEPS_PERIOD = 16_384  # per (half-)period solve
DEFAULT_MAX_STEPS_TRANSIENT = 262_144
TRANSIENT_DECAY = 30.0  # integrate until exp(-2 pi (alpha / w) n) < exp(-30) ~ 1e-13
N_GRID = 64  # samples per half period used to locate the extremum of m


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
    if regime == "nonstiff":
        return dfx.Dopri8()
    if regime == "stiff":
        return dfx.Kvaerno5(root_finder=dfx.with_stepsize_controller_tols(optx.Chord)())
    raise ValueError(f"unknown regime {regime!r}: expected 'nonstiff' or 'stiff'")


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
    """(solver, controller) of the regime choose_regime(params, cond, f) selects, for steady_state's
    solver= / controller= arguments (so a jitted or vmapped caller can decide once, outside)."""
    regime = choose_regime(params, cond, f)
    rtol = DEFAULT_RTOL if rtol is None else rtol
    atol = DEFAULT_ATOL if atol is None else atol
    return default_solver(regime), default_controller(regime, rtol, atol)


def default_controller(regime: str = "nonstiff", rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL):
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


def _regime_of(solver) -> str:
    return "stiff" if isinstance(solver, dfx.AbstractImplicitSolver) else "nonstiff"


# ----------------------------------------------------------------------------- integration core
def _result_code(result) -> Array:
    ok = result == dfx.RESULTS.successful
    maxs = result == dfx.RESULTS.max_steps_reached
    return jnp.where(ok, RESULT_OK, jnp.where(maxs, RESULT_MAX_STEPS, RESULT_SOLVER_FAILED))


def _first_failure(*codes) -> Array:
    out = jnp.asarray(RESULT_OK)
    for c in codes:
        out = jnp.where(out != RESULT_OK, out, c)
    return out


def _solve(vf, args, y0, t0, t1, ts, cfg, adjoint, step_ts=None):
    """One diffrax solve; returns (ys at ts with non-finite entries zeroed, [steps, rejected], code)."""
    controller = cfg["controller"]
    if step_ts is not None:
        if isinstance(controller, dfx.ClipStepSizeController):
            extra = step_ts if controller.step_ts is None else jnp.concatenate([controller.step_ts, step_ts])
            controller = dfx.ClipStepSizeController(controller.controller, step_ts=extra,
                                                    jump_ts=controller.jump_ts)
        else:
            controller = dfx.ClipStepSizeController(controller, step_ts=step_ts)
    sol = dfx.diffeqsolve(
        dfx.ODETerm(vf), cfg["solver"], t0, t1, None, y0, args,
        saveat=dfx.SaveAt(ts=ts), stepsize_controller=controller, adjoint=adjoint,
        max_steps=cfg["max_steps"], throw=False,
    )
    code = _result_code(sol.result)
    ys = sol.ys
    finite = jnp.isfinite(ys)
    code = jnp.where((code == RESULT_OK) & ~jnp.all(finite), RESULT_NONFINITE, code)
    ys = jnp.where(finite, ys, 0.0)  # diffrax fills unreached save slots with inf
    stats = jnp.stack([sol.stats["num_steps"], sol.stats["num_rejected_steps"]]).astype(jnp.int32)
    return ys, stats, code


def _augmented(vf, n_state, n_dyn):
    """Vector field of the state plus its variational equations dV/dtau = (df/dy) V, V of shape
    (n_state, n_dyn) (sensitivity of the state to the dynamic initial states). The variational part
    is evaluated at stop_gradient(y, args): its value is exact, and reverse-mode gradients flow only
    through the state (the sensitivities are used gradient-stopped)."""

    def avf(t, Y, args):
        y = Y[:n_state]
        V = Y[n_state:].reshape(n_state, n_dyn)
        dy = vf(t, y, args)
        ysg, asg = jax.lax.stop_gradient(y), jax.lax.stop_gradient(args)
        _, lin = jax.linearize(lambda z: vf(t, z, asg), ysg)
        dV = jax.vmap(lin, in_axes=1, out_axes=1)(V)
        return jnp.concatenate([dy, dV.reshape(-1)])

    return avf


def _newton_cfg(cfg, newton_rtol):
    """cfg with the controller's rtol/atol loosened to newton_rtol (inexact Newton iterations)."""
    ctrl = cfg["controller"]
    inner = ctrl.controller if isinstance(ctrl, dfx.ClipStepSizeController) else ctrl
    if not isinstance(inner, dfx.PIDController) or newton_rtol is None:
        return cfg
    # jnp.maximum, not float(): the controller's tolerances may be traced arrays
    rtol = jnp.maximum(inner.rtol, newton_rtol)
    atol = jnp.maximum(inner.atol, 1e-2 * newton_rtol)
    inner = eqx.tree_at(lambda c: (c.rtol, c.atol), inner, (rtol, atol))
    if isinstance(ctrl, dfx.ClipStepSizeController):
        inner = eqx.tree_at(lambda c: c.controller, ctrl, inner)
    return dict(cfg, controller=inner)


def _shoot(vf, args, dyn_guess, n_aux, ext, cfg, adjoint, newton_tol, newton_max_steps, n_grid,
           newton_rtol=1e-7, correction_tol=1e-4):
    """Half-period shooting for the antisymmetric periodic orbit (see module docstring).

    Newton iterations (gradient-stopped, inexact: solves at newton_rtol) integrate the state with its
    variational equations, so each iteration is one plain solve giving r and J = dr/dy0. The final
    accurate solve (rtol of cfg, differentiable) starts at the Newton root y* and gives r(y*, theta),
    J, and the sensitivities D of the outputs; the start state is y0 = y* + dy, dy = -J^{-1} r, and
    outputs are linearized, out + D dy: exact to O(|dy|^2) in value, exact implicit-function
    derivative. The extremum time of component `ext` comes from the last Newton iterate's samples.

    ext: the observable whose maximum over the period is wanted: a state component (int), a callable
    obs(t, y, args) that is odd under the half-period symmetry, or None.

    Returns dict: y0 (dynamic start state, differentiable), y_half (full state at tau = 1/2 from a
    start with zero auxiliary states), ext (max over the period of the observable `ext`, or None),
    stats [steps, rejected], code."""
    n_dyn = dyn_guess.shape[0]
    n_state = n_dyn + n_aux
    avf = _augmented(vf, n_state, n_dyn)
    V0 = jnp.concatenate([jnp.eye(n_dyn), jnp.zeros((n_aux, n_dyn))]).reshape(-1)
    aux0 = jnp.zeros(n_aux)
    args_sg = jax.lax.stop_gradient(args)
    ncfg = _newton_cfg(cfg, newton_rtol)
    grid = jnp.linspace(0.0, 0.5, n_grid + 1)
    eye = jnp.eye(n_dyn)

    def start(d):
        return jnp.concatenate([d, aux0, V0])

    def body(c):
        k, y, _, dn, st, code = c
        ys, sti, cdi = _solve(avf, args_sg, start(y), 0.0, 0.5, grid, ncfg, adjoint)
        end = ys[-1]
        r = end[:n_dyn] + y
        J = end[n_state:].reshape(n_state, n_dyn)[:n_dyn] + eye
        delta = jnp.linalg.solve(J, r)
        ok = (cdi == RESULT_OK) & jnp.all(jnp.isfinite(delta))
        y_new = jnp.where(ok, y - delta, y)
        dn_new = jnp.where(ok, jnp.max(jnp.abs(delta)), jnp.inf)
        code_new = jnp.where(cdi != RESULT_OK, cdi, jnp.where(ok, RESULT_OK, RESULT_NONFINITE))
        return k + 1, y_new, ys[:, :n_state], dn_new, st + sti, code_new

    def cond(c):
        k, _, _, dn, _, code = c
        return (k < newton_max_steps) & (dn > newton_tol) & (code == RESULT_OK)

    y_g = jax.lax.stop_gradient(dyn_guess)
    init = (jnp.asarray(0), y_g, jnp.zeros((n_grid + 1, n_state)), jnp.asarray(jnp.inf),
            jnp.zeros(2, jnp.int32), jnp.asarray(RESULT_OK))
    _, y_star, samples, dn, st_n, code_n = jax.lax.while_loop(cond, body, init)
    y_star = jax.lax.stop_gradient(jnp.where(jnp.all(jnp.isfinite(y_star)), y_star, y_g))
    code_n = jnp.where((code_n == RESULT_OK) & (dn > newton_tol), RESULT_ROOT_FAILED, code_n)

    if ext is None:
        out_ts, step_ts, sign = grid[-1:], None, None
    else:
        samples = jax.lax.stop_gradient(samples)
        obs = observable(ext)
        dys = jax.vmap(lambda t, y: rate_along_flow(vf, obs, t, y, args_sg))(grid, samples)
        yv = jax.vmap(lambda t, y: obs(t, y, args_sg))(grid, samples)
        t_full = jnp.concatenate([grid[:-1], grid[:-1] + 0.5])
        tstar = periodic_argmax(t_full, jnp.concatenate([yv[:-1], -yv[:-1]]),
                                jnp.concatenate([dys[:-1], -dys[:-1]]), 1.0)
        second = tstar >= 0.5
        sign = jnp.where(second, -1.0, 1.0)
        te = jnp.clip(jnp.where(second, tstar - 0.5, tstar), 0.0, 0.5 - 1e-9)
        out_ts = jnp.stack([te, jnp.asarray(0.5)])
        step_ts = te[None]

    ys_o, st_o, code_o = _solve(avf, args, start(y_star), 0.0, 0.5, out_ts, cfg, adjoint, step_ts=step_ts)
    sens = jax.lax.stop_gradient(ys_o[:, n_state:].reshape(-1, n_state, n_dyn))
    end = ys_o[-1, :n_state]
    r = end[:n_dyn] + y_star
    J = sens[-1, :n_dyn] + eye
    dy = -jnp.linalg.solve(J, r)
    dy_ok = jnp.all(jnp.isfinite(dy)) & (jnp.max(jnp.abs(jax.lax.stop_gradient(dy))) <= correction_tol)
    dy = jnp.where(jnp.all(jnp.isfinite(dy)), dy, 0.0)
    y_half = end + sens[-1] @ dy
    if ext is None:
        ext_val = None
    else:
        y_mark = ys_o[0, :n_state] + sens[0] @ dy
        ext_val = sign * vertex_value(vf, te, y_mark, args, ext, 0.5 / n_grid)
    code_p = jnp.where(dy_ok, RESULT_OK, RESULT_ROOT_FAILED)
    return dict(
        y0=y_star + dy, y_half=y_half, ext=ext_val,
        stats=st_n + st_o, code=_first_failure(code_n, code_o, code_p),
    )


def _transient(vf, args, y_init, n_periods, n_aux, ext, cfg, cfg_long, adjoint, n_grid):
    """Plain long transient: integrate n_periods periods from y_init, then the last period with the
    projections (auxiliary states reset to 0). The extremum times of component `ext` are located on
    the second-to-last period (periodic to the transient residual) and stepped to exactly in the last.

    Returns dict: y_end (full state at the end of the last period),
    ext (half of max - min of component ext over the last period, or None), stats, code."""
    n_dyn = y_init.shape[0] - n_aux
    N = jnp.asarray(n_periods, dtype=float)
    grid = jnp.linspace(0.0, 1.0, 2 * n_grid + 1)
    ys_a, st_a, code_a = _solve(vf, args, y_init, 0.0, N, N - 1.0 + grid, cfg_long, adjoint)
    y_n = ys_a[-1]
    y_b0 = jnp.concatenate([y_n[:n_dyn], jnp.zeros(n_aux)])
    if ext is None:
        ys_b, st_b, code_b = _solve(vf, args, y_b0, N, N + 1.0, (N + 1.0)[None], cfg, adjoint)
        ext_amp = None
    else:
        args_sg = jax.lax.stop_gradient(args)
        ys_sg = jax.lax.stop_gradient(ys_a[:-1])
        ts = N - 1.0 + grid[:-1]
        dys = jax.vmap(lambda t, y: vf(t, y, args_sg))(ts, ys_sg)[:, ext]
        yv = ys_sg[:, ext]
        t_max = periodic_argmax(ts, yv, dys, 1.0) + 1.0
        t_min = periodic_argmax(ts, -yv, -dys, 1.0) + 1.0
        hi = N + 1.0 - 1e-9
        t_max, t_min = jnp.minimum(t_max, hi), jnp.minimum(t_min, hi)
        first_is_max = t_max <= t_min
        marks = jnp.stack([jnp.minimum(t_max, t_min), jnp.maximum(t_max, t_min)])
        ys_b, st_b, code_b = _solve(vf, args, y_b0, N, N + 1.0, jnp.concatenate([marks, (N + 1.0)[None]]),
                                    cfg, adjoint, step_ts=marks)
        vert = [vertex_value(vf, marks[i], ys_b[i], args, ext, 0.5 / n_grid) for i in (0, 1)]
        v_max = jnp.where(first_is_max, vert[0], vert[1])
        v_min = jnp.where(first_is_max, vert[1], vert[0])
        ext_amp = 0.5 * (v_max - v_min)
    return dict(y_end=ys_b[-1], ext=ext_amp, stats=st_a + st_b, code=_first_failure(code_a, code_b))


def default_transient_periods(cond: Condition) -> Array:
    """Periods of plain transient for an e^-30 decay of the slowest mode, exp(-2 pi alpha / w n)."""
    n = jnp.ceil(TRANSIENT_DECAY / (TWO_PI * cond.alpha / cond.omega))
    return jax.lax.stop_gradient(jnp.clip(n, 4.0, 4000.0))


def _cfgs(solver, controller, rtol, atol, max_steps, max_steps_transient):
    solver = default_solver("nonstiff") if solver is None else solver
    if controller is None:
        controller = default_controller(_regime_of(solver), rtol, atol)
    ms = DEFAULT_MAX_STEPS_PERIOD if max_steps is None else int(max_steps)
    mst = DEFAULT_MAX_STEPS_TRANSIENT if max_steps_transient is None else int(max_steps_transient)
    return (dict(solver=solver, controller=controller, max_steps=ms),
            dict(solver=solver, controller=controller, max_steps=mst))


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


def _steady_state_impl(params, cond, f, model, drive, method, solver, controller, rtol, atol, max_steps,
                       max_steps_transient, n_transient_periods, adjoint, newton_tol, newton_max_steps,
                       n_grid, newton_rtol):
    check_model_drive(model, drive)
    if method not in ("shooting", "transient"):
        raise ValueError(f"unknown method {method!r}: expected 'shooting' or 'transient'")
    f = jnp.asarray(f, dtype=float)
    cfg, cfg_long = _cfgs(solver, controller, rtol, atol, max_steps, max_steps_transient)
    adjoint = dfx.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    args = element_args(params, cond, f, model)
    vf = vector_field(model, drive)
    n_dyn, ext = N_DYN[drive], M_INDEX[drive]
    if method == "shooting":
        guess = initial_guess(params, cond, f, model, drive, args)
        out = _shoot(vf, args, guess, N_AUX, ext, cfg, adjoint, newton_tol, newton_max_steps, n_grid,
                     newton_rtol)
        qc, qs = 2.0 * out["y_half"][n_dyn + 1], 2.0 * out["y_half"][n_dyn + 2]
    else:
        n_per = default_transient_periods(cond) if n_transient_periods is None else n_transient_periods
        y_init = jnp.zeros(n_dyn + N_AUX)
        out = _transient(vf, args, y_init, n_per, N_AUX, ext, cfg, cfg_long, adjoint, n_grid)
        qc, qs = out["y_end"][n_dyn + 1], out["y_end"][n_dyn + 2]
    m_hat = args.m_scale * out["ext"]
    ratio, storage, loss, tan_delta = moduli_from_projections(qc, qs, drive)
    diss = dissipation_per_cycle(cond.modulus0, amplitude(f), qs)
    code = out["code"]
    vals = jnp.stack([ratio, storage, loss, tan_delta, m_hat, diss])
    code = jnp.where((code == RESULT_OK) & ~jnp.all(jnp.isfinite(vals)), RESULT_NONFINITE, code)
    ok = code == RESULT_OK
    placeholder = jnp.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    vals = jnp.where(ok, jnp.where(jnp.isfinite(vals), vals, 0.0), placeholder)
    steps, rej = out["stats"][0], out["stats"][1]
    bc = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), f.shape)  # noqa: E731
    return SteadyState(
        modulus_ratio=vals[0], storage=vals[1], loss=vals[2], tan_delta=vals[3], m_hat=vals[4],
        dissipation=vals[5], n_steps=steps, n_rejected=rej, n_rhs=steps * rhs_per_step(cfg["solver"]),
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


def steady_state(
    params: STZParams,
    cond: Condition,
    f,
    *,
    model: str = "nonlinear",
    drive: str = "stress",
    method: str = "shooting",
    solver=None,
    controller=None,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    max_steps: int | None = None,
    max_steps_transient: int | None = None,
    n_transient_periods=None,
    adjoint=None,
    newton_tol: float = 1e-6,
    newton_max_steps: int = 16,
    newton_rtol: float = 1e-7,
    n_grid: int = N_GRID,
) -> SteadyState:
    """Periodic steady state of one element (scalar cond and f; jax.vmap for batches).

    model: "nonlinear" (Eqs. 4-5) or "linear" (linearized). drive: "stress" (s = modulus0 f sin wt;
    states m, gpl) or "strain" (gamma = f sin wt; states s, m, gpl). method: "shooting" (periodic
    steady state, Newton on the half-period antisymmetry residual, implicit-function gradients) or
    "transient" (plain integration from m = 0 for n_transient_periods, default
    ceil(30 w / (2 pi alpha)) clipped to [4, 4000], then one period).

    solver / controller: diffrax objects (time unit one period, states O(1)). Default (both None): with
    concrete inputs, choose_solver(params, cond, f, rtol, atol), i.e. Kvaerno5 + the stiff controller
    where stiffness_ratio > STIFF_THRESHOLD anywhere in the batch, else Dopri8 + PID(rtol, atol); under
    jax.jit / jax.vmap (traced inputs) the values cannot be inspected and the nonstiff default is used
    (it stays correct up to stiffness ~1e4, slower; beyond, it reports max_steps): call choose_solver
    outside and pass its solver and controller. float32 inputs (or jax_enable_x64 off) raise TypeError. max_steps: per (half-)period solve;
    max_steps_transient: for the long transient solve. adjoint: for the differentiable solves
    (default RecursiveCheckpointAdjoint, reverse mode; pass diffrax.ForwardMode() for jax.jvp/jacfwd).
    chi = closed_form.chi(params, cond, f) is fixed during the solve.

    Compiled with eqx.filter_jit: Python floats are static, so pass f (and any swept value) as a jax
    array to avoid a recompile per value. Batches: jax.vmap(lambda c, f: steady_state(params, c, f)).
    Under vmap every element runs as many Newton iterations / steps as the slowest one: group
    conditions of similar stiffness (alpha cosh(x_hat) / w, element.stiffness_ratio) in one batch.
    """
    _check_float64(params, cond, f)
    if solver is None and controller is None and _is_concrete((params, cond, f)):
        solver, controller = choose_solver(params, cond, f, rtol, atol)
    return _steady_state_jit(params, cond, f, model=model, drive=drive, method=method, solver=solver,
                             controller=controller, rtol=rtol, atol=atol, max_steps=max_steps,
                             max_steps_transient=max_steps_transient, n_transient_periods=n_transient_periods,
                             adjoint=adjoint, newton_tol=newton_tol, newton_max_steps=newton_max_steps,
                             newton_rtol=newton_rtol, n_grid=n_grid)


@eqx.filter_jit
def _steady_state_jit(params, cond, f, *, model, drive, method, solver, controller, rtol, atol, max_steps,
                      max_steps_transient, n_transient_periods, adjoint, newton_tol, newton_max_steps,
                      newton_rtol, n_grid) -> SteadyState:
    return _steady_state_impl(params, cond, f, model, drive, method, solver, controller, rtol, atol,
                              max_steps, max_steps_transient, n_transient_periods, adjoint, newton_tol,
                              newton_max_steps, n_grid, newton_rtol)


def check_result(ss: SteadyState) -> None:
    """Raise SolveError if any ss.result != 0, naming each failed point (wave, p, f, alpha/w) and why."""
    codes = np.atleast_1d(np.asarray(ss.result))
    if not np.any(codes != RESULT_OK):
        return
    flat = lambda x: np.broadcast_to(np.asarray(x), np.asarray(ss.result).shape).reshape(-1)  # noqa: E731
    f, p, is_p, a, w = (flat(v) for v in (ss.f, ss.p, ss.is_p, ss.alpha, ss.omega))
    codes = codes.reshape(-1)
    bad = np.nonzero(codes != RESULT_OK)[0]
    lines = []
    for i in bad[:20]:
        lines.append(f"  [{i}] wave={'P' if is_p[i] > 0.5 else 'S'} p={p[i] / 1e6:.6g} MPa f={f[i]:.6g} "
                     f"alpha/w={a[i] / w[i]:.6g}: code {codes[i]}: {describe_result(codes[i])}")
    if len(bad) > 20:
        lines.append(f"  ... and {len(bad) - 20} more")
    raise SolveError(f"{len(bad)} of {codes.size} steady-state solves failed:\n" + "\n".join(lines))


def _loop_impl(params, cond, f, model, drive, n, solver, controller, rtol, atol, max_steps, newton_tol,
               newton_max_steps, n_grid, newton_rtol):
    check_model_drive(model, drive)
    f = jnp.asarray(f, dtype=float)
    cfg, _ = _cfgs(solver, controller, rtol, atol, max_steps, None)
    adjoint = dfx.RecursiveCheckpointAdjoint()
    args = element_args(params, cond, f, model)
    vf = vector_field(model, drive)
    n_dyn, ext = N_DYN[drive], M_INDEX[drive]
    guess = initial_guess(params, cond, f, model, drive, args)
    out = _shoot(vf, args, guess, N_AUX, ext, cfg, adjoint, newton_tol, newton_max_steps, n_grid, newton_rtol)
    g_half = out["y_half"][n_dyn]
    # centre gpl so that gpl(t + T/2) = -gpl(t) (the plastic strain's constant is arbitrary)
    y0 = jnp.concatenate([out["y0"], jnp.stack([-0.5 * g_half, 0.0, 0.0])])
    tau = jnp.linspace(0.0, 1.0, n)
    ys, _, code = _solve(vf, args, y0, 0.0, 1.0, tau, cfg, adjoint)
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
    return t, s, gamma, m, _first_failure(out["code"], code).astype(jnp.int32)


@eqx.filter_jit
def loop(params: STZParams, cond: Condition, f, *, model: str = "nonlinear", drive: str = "stress",
         n: int = 256, solver=None, controller=None, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
         max_steps: int | None = None, newton_tol: float = 1e-6, newton_max_steps: int = 16,
         newton_rtol: float = 1e-7, n_grid: int = N_GRID, with_result: bool = False):
    """One steady period of the element: (t [s], s [Pa], gamma [-], m [-]), n points from t = 0 to
    t = 2 pi / w inclusive (a closed loop). gpl is centred (gpl(t + T/2) = -gpl(t)).
    with_result=True appends the result code (0 ok) as a fifth element."""
    t, s, gamma, m, code = _loop_impl(params, cond, f, model, drive, n, solver, controller, rtol, atol,
                                      max_steps, newton_tol, newton_max_steps, n_grid, newton_rtol)
    if with_result:
        return t, s, gamma, m, code
    return t, s, gamma, m


__all__ = [
    "RESULT_MAX_STEPS", "RESULT_NONFINITE", "RESULT_OK", "RESULT_OUTSIDE_TABLE", "RESULT_ROOT_FAILED",
    "RESULT_SOLVER_FAILED",
    "STIFF_THRESHOLD", "SolveError", "SteadyState", "check_result", "check_result_codes", "choose_regime",
    "choose_solver",
    "default_controller", "default_solver",
    "default_transient_periods", "describe_result", "loop", "rhs_per_step", "steady_state",
]

