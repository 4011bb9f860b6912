"""The periodic-orbit engine: one diffrax segment solve, half-period shooting for antisymmetric
periodic orbits, and the plain long transient that serves as their reference.

Used by the driven element (stzjax.solve), the resonator (stzjax.resonator) and the element table's
build (stzjax.element_table), through the public names below only. Nothing here knows the STZ
equations: a caller passes a vector field vf(t, y, args) in time units of one drive period, whose
state is [dynamic states..., auxiliary quadratures...] and which is odd under (t -> t + 1/2, y -> -y).

    SolverConfig                    how orbits are solved: diffrax solver and controller, tolerances,
                                    max steps, shooting or transient, Newton settings (one frozen object)
    solve_segment(vf, args, y0, t0, t1, ts, config, adjoint, step_ts=None) -> (ys, stats, code)
    shoot(vf, args, dyn_guess, n_aux, ext, config) -> Orbit
    transient(vf, args, y_init, n_periods, n_aux, ext, config) -> Transient

Shooting: the steady state is the root of the half-period residual r(y0) = Phi_{1/2}(y0) + y0 over the
dynamic states only. Newton on r, each iteration ONE plain diffrax solve of the state with its
variational equations (J = dr/dy0 exact) at the loose newton_rtol (inexact Newton; gradient-stopped).
Then one accurate (rtol) differentiable half-period solve from the Newton root y* gives r(y*, theta), J
and the sensitivities D of the outputs; the start state is y0 = y* + dy, dy = -J^{-1} r(y*, theta), and
every output is linearized, out + D dy: in value one more exact Newton correction, in derivative exactly
the implicit-function theorem, -D J^{-1} dr/dtheta (reverse mode, or forward mode with
adjoint=diffrax.ForwardMode()). The maximum of an observable over the period is located from the last
Newton iterate's samples (cubic Hermite), stepped to exactly, and refined by the vertex formula
(stzjax.harmonics.vertex_value).

Every solve runs with throw=False; its result, a Newton failure and any non-finite state become a
stzjax.results.Result code, and unreached save slots (diffrax fills them with inf) are zeroed.
"""

from __future__ import annotations

import dataclasses

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from .choices import check_choice
from .harmonics import observable, periodic_argmax, rate_along_flow, vertex_value
from .results import Result, first_failure

DEFAULT_RTOL = 1e-10
DEFAULT_ATOL = 1e-12
DEFAULT_MAX_STEPS_PERIOD = 16_384  # per (half-)period solve
DEFAULT_MAX_STEPS_TRANSIENT = 262_144
N_GRID = 64  # samples per half period used to locate the extremum of an observable
METHODS = ("shooting", "transient")


class SolverConfig(eqx.Module):
    """How periodic orbits are solved, as one frozen object (diffrax's solver=/stepsize_controller= in
    one place). Pass it as `config=`; `config.replace(rtol=1e-8)` gives a changed copy.

    solver, controller: diffrax objects (time unit: one drive period, states O(1)); None leaves the
        choice to the caller's regime defaults (stzjax.solve.default_solver / default_controller).
    rtol, atol: tolerances of the default controller (ignored when a controller is given).
    max_steps: per (half-)period solve; max_steps_transient: for the long transient solve.
    method: "shooting" (periodic steady state by Newton) or "transient" (plain integration, the reference).
    n_transient_periods: periods of plain transient (None: the caller's decay-based default).
    adjoint: for the differentiable solves (None: diffrax.RecursiveCheckpointAdjoint, reverse mode; pass
        diffrax.ForwardMode() for jax.jvp / jacfwd).
    newton_tol, newton_max_steps, newton_rtol: Newton stops when max |delta y0| <= newton_tol, after at most
        newton_max_steps iterations, each solved at the loose newton_rtol.
    correction_tol: the final orbit must be periodic to this (max |dy|), else ROOT_FAILED.
    n_grid: samples per half period used to locate an observable's maximum.
    """

    solver: object = None
    controller: object = None
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    max_steps: int = eqx.field(static=True, default=DEFAULT_MAX_STEPS_PERIOD)
    max_steps_transient: int = eqx.field(static=True, default=DEFAULT_MAX_STEPS_TRANSIENT)
    method: str = eqx.field(static=True, default="shooting")
    n_transient_periods: object = None
    adjoint: object = None
    newton_tol: float = 1e-6
    newton_max_steps: int = eqx.field(static=True, default=16)
    newton_rtol: float = 1e-7
    correction_tol: float = 1e-4
    n_grid: int = eqx.field(static=True, default=N_GRID)

    def __check_init__(self):
        check_choice("method", self.method, METHODS)

    def replace(self, **changes) -> "SolverConfig":
        """A copy with `changes` (field names checked; None values for max_steps* mean the default)."""
        names = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(changes) - names)
        if bad:
            hint = " (the element's kind is the keyword `kind`, not `model`)" if "model" in bad else ""
            raise TypeError(f"unknown solver option(s) {bad}: choose from {sorted(names)}{hint}")
        defaults = {"max_steps": DEFAULT_MAX_STEPS_PERIOD, "max_steps_transient": DEFAULT_MAX_STEPS_TRANSIENT}
        changes = {k: (defaults[k] if v is None and k in defaults else v) for k, v in changes.items()}
        for k in ("max_steps", "max_steps_transient", "newton_max_steps", "n_grid"):
            if k in changes:
                changes[k] = int(changes[k])
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_options(cls, config: "SolverConfig | None" = None, **options) -> "SolverConfig":
        """config (default SolverConfig()) with keyword options applied: lets a call spell one option
        (`steady_state(..., rtol=1e-8)`) while the code below it sees one object."""
        config = cls() if config is None else config
        return config.replace(**options) if options else config

    @property
    def resolved_adjoint(self):
        return dfx.RecursiveCheckpointAdjoint() if self.adjoint is None else self.adjoint


class Orbit(eqx.Module):
    """Result of `shoot`: y0 (dynamic start state, differentiable), y_half (full state at t = 1/2 from a
    start with zero auxiliary states), ext (max over the period of the observable `ext`, or None),
    stats [steps, rejected], code (Result)."""

    y0: Array
    y_half: Array
    ext: Array | None
    stats: Array
    code: Array


class Transient(eqx.Module):
    """Result of `transient`: y_end (full state at the end of the last period), ext (half of max - min of
    the observable over the last period, or None), stats [steps, rejected], code (Result)."""

    y_end: Array
    ext: Array | None
    stats: Array
    code: Array


# ----------------------------------------------------------------------------- integration core
def result_from_diffrax(result) -> Array:
    """The Result code of a diffrax solution's `result`."""
    ok = result == dfx.RESULTS.successful
    maxs = result == dfx.RESULTS.max_steps_reached
    return jnp.where(ok, Result.OK, jnp.where(maxs, Result.MAX_STEPS, Result.SOLVER_FAILED))


def solve_segment(vf, args, y0, t0, t1, ts, config: SolverConfig, adjoint, step_ts=None, max_steps=None):
    """One diffrax solve of vf from (t0, y0) to t1 with config's solver and controller (step_ts: times the
    steps must hit). Returns (ys at ts with non-finite entries zeroed, [steps, rejected], code)."""
    controller = config.controller
    if step_ts is not None:
        if isinstance(controller, dfx.ClipStepSizeController):
            extra = step_ts if controller.step_ts is None else jnp.concatenate([controller.step_ts, step_ts])
            controller = dfx.ClipStepSizeController(controller.controller, step_ts=extra,
                                                    jump_ts=controller.jump_ts)
        else:
            controller = dfx.ClipStepSizeController(controller, step_ts=step_ts)
    sol = dfx.diffeqsolve(
        dfx.ODETerm(vf), config.solver, t0, t1, None, y0, args,
        saveat=dfx.SaveAt(ts=ts), stepsize_controller=controller, adjoint=adjoint,
        max_steps=config.max_steps if max_steps is None else max_steps, throw=False,
    )
    code = result_from_diffrax(sol.result)
    ys = sol.ys
    finite = jnp.isfinite(ys)
    code = jnp.where((code == Result.OK) & ~jnp.all(finite), Result.NONFINITE, code)
    ys = jnp.where(finite, ys, 0.0)  # diffrax fills unreached save slots with inf
    stats = jnp.stack([sol.stats["num_steps"], sol.stats["num_rejected_steps"]]).astype(jnp.int32)
    return ys, stats, code


def augmented_vector_field(vf, n_state, n_dyn):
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


def newton_config(config: SolverConfig) -> SolverConfig:
    """config with the controller's rtol/atol loosened to config.newton_rtol (inexact Newton iterations)."""
    ctrl, newton_rtol = config.controller, config.newton_rtol
    inner = ctrl.controller if isinstance(ctrl, dfx.ClipStepSizeController) else ctrl
    if not isinstance(inner, dfx.PIDController) or newton_rtol is None:
        return config
    # jnp.maximum, not float(): the controller's tolerances may be traced arrays
    rtol = jnp.maximum(inner.rtol, newton_rtol)
    atol = jnp.maximum(inner.atol, 1e-2 * newton_rtol)
    inner = eqx.tree_at(lambda c: (c.rtol, c.atol), inner, (rtol, atol))
    if isinstance(ctrl, dfx.ClipStepSizeController):
        inner = eqx.tree_at(lambda c: c.controller, ctrl, inner)
    return dataclasses.replace(config, controller=inner)


def shoot(vf, args, dyn_guess, n_aux: int, ext, config: SolverConfig) -> Orbit:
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
    stats [steps, rejected], code.

    config: a SolverConfig with solver and controller set (not None), passed whole (its adjoint is the solves')."""
    adjoint = config.resolved_adjoint
    newton_tol, newton_max_steps, n_grid = config.newton_tol, config.newton_max_steps, config.n_grid
    n_dyn = dyn_guess.shape[0]
    n_state = n_dyn + n_aux
    avf = augmented_vector_field(vf, n_state, n_dyn)
    V0 = jnp.concatenate([jnp.eye(n_dyn), jnp.zeros((n_aux, n_dyn))]).reshape(-1)
    aux0 = jnp.zeros(n_aux)
    args_sg = jax.lax.stop_gradient(args)
    ncfg = newton_config(config)
    grid = jnp.linspace(0.0, 0.5, n_grid + 1)
    eye = jnp.eye(n_dyn)

    def start(d):
        return jnp.concatenate([d, aux0, V0])

    def body(c):
        k, y, _, dn, st, code = c
        ys, sti, cdi = solve_segment(avf, args_sg, start(y), 0.0, 0.5, grid, ncfg, adjoint)
        end = ys[-1]
        r = end[:n_dyn] + y
        J = end[n_state:].reshape(n_state, n_dyn)[:n_dyn] + eye
        delta = jnp.linalg.solve(J, r)
        ok = (cdi == Result.OK) & jnp.all(jnp.isfinite(delta))
        y_new = jnp.where(ok, y - delta, y)
        dn_new = jnp.where(ok, jnp.max(jnp.abs(delta)), jnp.inf)
        code_new = jnp.where(cdi != Result.OK, cdi, jnp.where(ok, Result.OK, Result.NONFINITE))
        return k + 1, y_new, ys[:, :n_state], dn_new, st + sti, code_new

    def cond(c):
        k, _, _, dn, _, code = c
        return (k < newton_max_steps) & (dn > newton_tol) & (code == Result.OK)

    y_g = jax.lax.stop_gradient(dyn_guess)
    init = (jnp.asarray(0), y_g, jnp.zeros((n_grid + 1, n_state)), jnp.asarray(jnp.inf),
            jnp.zeros(2, jnp.int32), jnp.asarray(Result.OK))
    _, y_star, samples, dn, st_n, code_n = jax.lax.while_loop(cond, body, init)
    y_star = jax.lax.stop_gradient(jnp.where(jnp.all(jnp.isfinite(y_star)), y_star, y_g))
    code_n = jnp.where((code_n == Result.OK) & (dn > newton_tol), Result.ROOT_FAILED, code_n)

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

    ys_o, st_o, code_o = solve_segment(avf, args, start(y_star), 0.0, 0.5, out_ts, config, adjoint, step_ts=step_ts)
    sens = jax.lax.stop_gradient(ys_o[:, n_state:].reshape(-1, n_state, n_dyn))
    end = ys_o[-1, :n_state]
    r = end[:n_dyn] + y_star
    J = sens[-1, :n_dyn] + eye
    dy = -jnp.linalg.solve(J, r)
    dy_ok = jnp.all(jnp.isfinite(dy)) & (jnp.max(jnp.abs(jax.lax.stop_gradient(dy))) <= config.correction_tol)
    dy = jnp.where(jnp.all(jnp.isfinite(dy)), dy, 0.0)
    y_half = end + sens[-1] @ dy
    if ext is None:
        ext_val = None
    else:
        y_mark = ys_o[0, :n_state] + sens[0] @ dy
        ext_val = sign * vertex_value(vf, te, y_mark, args, ext, 0.5 / n_grid)
    code_p = jnp.where(dy_ok, Result.OK, Result.ROOT_FAILED)
    return Orbit(y0=y_star + dy, y_half=y_half, ext=ext_val, stats=st_n + st_o,
                 code=first_failure(code_n, code_o, code_p))


def transient(vf, args, y_init, n_periods, n_aux: int, ext, config: SolverConfig) -> Transient:
    """Plain long transient: integrate n_periods periods from y_init, then the last period with the
    projections (auxiliary states reset to 0). The extremum times of component `ext` are located on
    the second-to-last period (periodic to the transient residual) and stepped to exactly in the last.

    The long part runs with config.max_steps_transient, the last period with config.max_steps.
    Returns a Transient: y_end (full state at the end of the last period), ext (half of max - min of
    component ext over the last period, or None), stats, code."""
    adjoint = config.resolved_adjoint
    n_grid = config.n_grid
    n_dyn = y_init.shape[0] - n_aux
    N = jnp.asarray(n_periods, dtype=float)
    grid = jnp.linspace(0.0, 1.0, 2 * n_grid + 1)
    ys_a, st_a, code_a = solve_segment(vf, args, y_init, 0.0, N, N - 1.0 + grid, config, adjoint,
                                     max_steps=config.max_steps_transient)
    y_n = ys_a[-1]
    y_b0 = jnp.concatenate([y_n[:n_dyn], jnp.zeros(n_aux)])
    if ext is None:
        ys_b, st_b, code_b = solve_segment(vf, args, y_b0, N, N + 1.0, (N + 1.0)[None], config, adjoint)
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
        ys_b, st_b, code_b = solve_segment(vf, args, y_b0, N, N + 1.0, jnp.concatenate([marks, (N + 1.0)[None]]),
                                    config, adjoint, step_ts=marks)
        vert = [vertex_value(vf, marks[i], ys_b[i], args, ext, 0.5 / n_grid) for i in (0, 1)]
        v_max = jnp.where(first_is_max, vert[0], vert[1])
        v_min = jnp.where(first_is_max, vert[1], vert[0])
        ext_amp = 0.5 * (v_max - v_min)
    return Transient(y_end=ys_b[-1], ext=ext_amp, stats=st_a + st_b, code=first_failure(code_a, code_b))


__all__ = [
    "DEFAULT_ATOL", "DEFAULT_MAX_STEPS_PERIOD", "DEFAULT_MAX_STEPS_TRANSIENT", "DEFAULT_RTOL", "METHODS", "Orbit",
    "SolverConfig", "Transient", "shoot", "solve_segment", "transient",
]
