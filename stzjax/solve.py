"""Driven STZ element in diffrax: periodic steady state by half-period shooting, and the plain
long transient as the reference; result flags (never a silent NaN); the hysteresis loop.

Public API
----------
steady_state(params, cond, f, *, kind, drive, config=SolverConfig(), **options) -> SteadyState
    (jit-compiled, vmappable, differentiable w.r.t. params and cond leaves; options are SolverConfig
    fields, e.g. rtol=1e-8, method="transient")
steady_state_batch(params, cond, f, *, kind, drive, config, batch_size=16) -> SteadyState
    (many points: sorted by stiffness, each regime on its own solver, chunks of neighbours)
check_result(ss) -> None     raises SolveError naming each failed (wave, p, f, alpha/w) and why
loop(params, cond, f, *, kind, drive, n=256) -> (t, s, gamma, m) over one steady period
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

Stiff regime: the deviation form
--------------------------------
In the standard form h = sinh x - m cosh x is a difference of two numbers of size cosh x: the rounding of m
is amplified alpha cosh(x) / w times, and at stiffness 1e5 Kvaerno5 already reports max_steps at rtol 1e-10
(tests/test_stiff_element.py, at the library before this form was used here). form="auto" (the
default) therefore integrates the stress-driven nonlinear element in deviation form
(element.deviation_vector_field: the lag d = (tanh x - m) / m_scale, h = d cosh x a product) whenever it
shoots on an implicit solver, i.e. wherever choose_regime says "stiff"; Qc, Qs are then K times its
projections Pc, Ps. tests/test_stiff_element.py checks it against an independent solver at stiffness 1e5,
1e7 and the element table's edge (3.9e9). The strain-driven nonlinear element has its own deviation form
(element.strain_deviation_vector_field: sigma a state, u replaced by d), chosen by the same rule: its standard form
reaches max_steps past stiffness ~2e4 (tests/test_strain_deviation.py). The linear model keeps the standard form.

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
    deviation_m,
    deviation_vector_field,
    element_args,
    initial_guess,
    stiffness_ratio,
    strain_deviation_m,
    strain_deviation_vector_field,
    vector_field,
)
from .jit import compiled
from .harmonics import dissipation_per_cycle, moduli_from_projections
from .orbit import SolverConfig, shoot, solve_segment, transient
from .params import Condition, STZParams, take_rows
from .precision import require_float64
from .results import Result, SolveError, describe_result, first_failure

# ----------------------------------------------------------------------------- defaults
REGIMES = ("nonstiff", "stiff")
FORMS = ("auto", "standard", "deviation")
TRANSIENT_DECAY = 30.0  # integrate until exp(-2 pi (alpha / w) n) < exp(-30) ~ 1e-13


#: stiffness_ratio (alpha cosh(x_hat) / w) above which choose_regime picks the stiff solver.
#: benchmarks/work_precision.py: an explicit solver's steps grow ~ linearly with the ratio (Dopri8
#: ~2.5 steps per unit per period), Kvaerno5's stay accuracy-limited; at rtol 1e-10 they cost the
#: same near 1e3 (alpha/w = 300, f = 1e-4: ratio 1081), and Dopri8 would hit max_steps near 6e3.
STIFF_THRESHOLD = 1000.0


def default_solver(regime: str = "nonstiff", rtol: float | None = None):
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
    steps at the same accuracy. The step bound is in default_controller. With rtol given, Chord runs at
    10 rtol (atol 0.1 rtol): at the controller's own tolerance it cannot converge past stiffness ~1e6
    (rounding of the stage values), and every step is rejected (element_table.node_solver, measured there).
    """
    if check_choice("regime", regime, REGIMES) == "nonstiff":
        return dfx.Dopri8()
    if rtol is None:
        return dfx.Kvaerno5(root_finder=dfx.with_stepsize_controller_tols(optx.Chord)())
    return dfx.Kvaerno5(root_finder=optx.Chord(rtol=10.0 * rtol, atol=0.1 * rtol))


def is_concrete(tree) -> bool:
    """True when no leaf of tree is a jax tracer (the inputs are values: solver choices can look at them)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def choose_regime(params: STZParams, cond: Condition, f, threshold: float = STIFF_THRESHOLD) -> str:
    """"stiff" if the largest element.stiffness_ratio over the (batched) inputs exceeds threshold,
    else "nonstiff". Needs concrete (not traced) inputs: call it outside jit / vmap."""
    if not is_concrete((params, cond, f)):
        raise TypeError("choose_regime needs concrete inputs (it inspects the values); call it outside "
                        "jax.jit / jax.vmap and pass the solver it implies to steady_state")
    r = np.asarray(_stiffness(params, cond, jnp.asarray(f, dtype=float)))
    return "stiff" if np.nanmax(r) > threshold else "nonstiff"


#: element.stiffness_ratio as one compiled call (eagerly it is ~10 dispatches, ~0.5 ms per single solve)
_stiffness = jax.jit(stiffness_ratio)


def choose_solver(params: STZParams, cond: Condition, f, rtol: float = None, atol: float = None):
    """(solver, controller) of the regime choose_regime(params, cond, f) selects, for SolverConfig's
    solver= / controller= fields (so a jitted or vmapped caller can decide once, outside)."""
    tol = {k: v for k, v in (("rtol", rtol), ("atol", atol)) if v is not None}
    c = regime_config(SolverConfig(**tol), choose_regime(params, cond, f))  # the one policy (regime_config)
    return c.solver, c.controller


def choose_config(params: STZParams, cond: Condition, f, config: SolverConfig | None = None) -> SolverConfig:
    """config with the solver and controller of choose_regime(params, cond, f) where both are unset
    (concrete inputs only: call it outside jax.jit / jax.vmap)."""
    config = _DEFAULT_CONFIG if config is None else config
    if config.solver is not None or config.controller is not None:
        return config
    return regime_config(config, choose_regime(params, cond, f))


_DEFAULT_CONFIG = SolverConfig()
_REGIME_CONFIGS: dict = {}
_OPTION_CONFIGS: dict = {}


def _config_of(config: SolverConfig | None, options: dict) -> SolverConfig:
    """SolverConfig.from_options(config, **options), memoized (building the module costs ~0.25 ms per call)."""
    if config is None and not options:
        return _DEFAULT_CONFIG
    try:
        key = (config, tuple(sorted(options.items())))
        return _OPTION_CONFIGS[key]
    except TypeError:  # unhashable (array) options
        return SolverConfig.from_options(config, **options)
    except KeyError:
        out = _OPTION_CONFIGS[key] = SolverConfig.from_options(config, **options)
        return out


def regime_config(config: SolverConfig, regime: str) -> SolverConfig:
    """The solver policy, in one place: config with the default solver and controller of `regime` at config's rtol /
    atol (default_solver, default_controller; choose_solver, choose_config and element_table.node_solver take
    theirs from here). Memoized: building
    the equinox modules costs ~0.3 ms, a third of a single solve (an unhashable config is built each time)."""
    try:
        return _REGIME_CONFIGS[(config, regime)]
    except (KeyError, TypeError) as missing:
        out = config.replace(solver=default_solver(regime, config.rtol),
                             controller=default_controller(regime, config.rtol, config.atol))
        if isinstance(missing, KeyError):
            _REGIME_CONFIGS[(config, regime)] = out
        return out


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


def resolve_form(form: str, model: str, drive: str, config: SolverConfig) -> str:
    """The element form steady_state integrates: "deviation" (element.deviation_vector_field for the stress
    drive, element.strain_deviation_vector_field for the strain drive) or "standard" (element.vector_field).
    "auto": deviation for the nonlinear element when shooting with an implicit solver (the stiff regime, where the
    standard form's h = sinh x - m cosh x loses digits to cancellation), standard otherwise. config must be
    resolved (solver set)."""
    check_choice("form", form, FORMS)
    deviation_ok = model == "nonlinear" and config.method == "shooting"
    if form == "deviation" and not deviation_ok:
        raise ValueError("form 'deviation' exists for the nonlinear element with method 'shooting' only, not "
                         f"model={model!r}, drive={drive!r}, method={config.method!r}")
    if form == "auto":
        return "deviation" if deviation_ok and regime_of(config.solver) == "stiff" else "standard"
    return form


def _steady_state_impl(params, cond, f, kind: str, drive: str, config: SolverConfig, form: str) -> SteadyState:
    check_model_drive(kind, drive)
    f = jnp.asarray(f, dtype=float)
    config = resolve_config(config)
    form = resolve_form(form, kind, drive, config)
    args = element_args(params, cond, f, kind)
    vf = vector_field(kind, drive)
    n_dyn, ext = N_DYN[drive], M_INDEX[drive]
    if form == "deviation" and drive == "stress":
        # state [d, Pc, Ps], d = (tanh x - m) / m_scale = -u at tau = 0 (x = 0); Qc, Qs = K (Pc, Ps)
        guess = -initial_guess(params, cond, f, kind, drive, args)
        out = shoot(deviation_vector_field(), args, guess, 2, deviation_m, config)
        qc, qs = 2.0 * args.K * out.y_half[1], 2.0 * args.K * out.y_half[2]
    elif form == "deviation":
        # state [sigma, d, g, Qc, Qs]: the standard strain-driven state with u replaced by d = tanh(x_hat sigma) /
        # m_scale - u, which is strain_deviation_m of the standard state (the map u <-> d is its own inverse)
        sig0, u0 = initial_guess(params, cond, f, kind, drive, args)
        d0 = strain_deviation_m(0.0, jnp.stack([sig0, u0]), args)
        out = shoot(strain_deviation_vector_field(), args, jnp.stack([sig0, d0]), N_AUX, strain_deviation_m, config)
        qc, qs = 2.0 * out.y_half[n_dyn + 1], 2.0 * out.y_half[n_dyn + 2]
    elif config.method == "shooting":
        guess = initial_guess(params, cond, f, kind, drive, args)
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


def steady_state(params: STZParams, cond: Condition, f, *, kind: str = "nonlinear", drive: str = "stress",
                 config: SolverConfig | None = None, form: str = "auto", **options) -> SteadyState:
    """Periodic steady state of one element (scalar cond and f; jax.vmap for batches).

    kind: the element's kind (element.KINDS), "nonlinear" (Eqs. 4-5) or "linear" (linearized). drive: "stress" (s = modulus0 f sin wt;
    states m, gpl) or "strain" (gamma = f sin wt; states s, m, gpl).
    config: a stzjax.orbit.SolverConfig (method "shooting": periodic steady state, Newton on the
    half-period antisymmetry residual, implicit-function gradients; "transient": plain integration from
    m = 0 for n_transient_periods, default ceil(30 w / (2 pi alpha)) clipped to [4, 4000], then one
    period; solver, controller, tolerances, max steps, adjoint, Newton settings). options: SolverConfig
    fields applied on top of config (e.g. rtol=1e-8, solver=diffrax.Tsit5(), method="transient").
    form: "auto" (deviation form where the solve is stiff, see the module docstring), "standard" or
    "deviation" (stress-driven nonlinear element, shooting only).

    Solver default (solver and controller both unset): with concrete inputs, choose_solver(params, cond,
    f, rtol, atol), i.e. Kvaerno5 + the stiff controller where stiffness_ratio > STIFF_THRESHOLD anywhere
    in the batch, else Dopri8 + PID(rtol, atol); under jax.jit / jax.vmap (traced inputs) the values
    cannot be inspected and the nonstiff default is used (it stays correct up to stiffness ~1e4, slower;
    beyond, it reports max_steps): call choose_config outside and pass it. float32 inputs (or
    jax_enable_x64 off) raise TypeError. chi = closed_form.chi(params, cond, f) is fixed during the solve.

    Compiled once per (kind, drive, config, form) (stzjax.jit.compiled); params, cond and f are traced (a new
    value, Python float or array, does not recompile; a new shape does). Batches: jax.vmap(lambda c, f: steady_state(params, c, f)).
    Under vmap every element runs as many Newton iterations / steps as the slowest one: group
    conditions of similar stiffness (alpha cosh(x_hat) / w, element.stiffness_ratio) in one batch.
    """
    require_float64("stzjax.solve.steady_state", params, cond, f)
    config = _config_of(config, options)
    if is_concrete((params, cond, f)):
        config = choose_config(params, cond, f, config)
    return compiled(_steady_state_impl, kind=kind, drive=drive, config=config, form=form)(params, cond, f)


def steady_state_batch(params: STZParams, cond: Condition, f, *, kind: str = "nonlinear", drive: str = "stress",
                       config: SolverConfig | None = None, form: str = "auto", batch_size: int = 16,
                       **options) -> SteadyState:
    """steady_state at many points: cond's leaves and f broadcast together (any shape; the SteadyState's
    fields have that shape). params are shared by all points.

    Under jax.vmap every element of a batch runs as many steps as its slowest one, and the stiffness
    (element.stiffness_ratio) of a data set's points spans decades. So, with concrete inputs and the
    solver left to the defaults: the points are sorted by stiffness, split by regime (each on its own
    solver and form, as steady_state would choose for it alone), and solved in vmapped chunks of up to
    batch_size neighbours, one compiled call per chunk: a chunk costs what its stiffest member costs. Traced inputs (inside jax.jit) cannot be inspected: then all points are one
    vmapped batch on config's solver (nonstiff default). kind / config / options / form: as steady_state.
    batch_size: the widest chunk (a power of two); chunks are compiled once per (regime, width)."""
    require_float64("stzjax.solve.steady_state_batch", params, cond, f)
    config = SolverConfig.from_options(config, **options)
    f = jnp.asarray(f, dtype=float)
    shape = jnp.broadcast_shapes(f.shape, *(jnp.shape(x) for x in jax.tree.leaves(cond)))
    flat = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), shape).reshape(-1)  # noqa: E731
    cond_flat, f_flat = jax.tree.map(flat, cond), flat(f)
    n = f_flat.shape[0]
    if not is_concrete((params, cond, f)):
        ss = compiled(_batch_impl, kind=kind, drive=drive, config=config, form=form, width=n)(params, cond_flat, f_flat)
        return jax.tree.map(lambda x: x.reshape(shape), ss)
    if config.solver is None and config.controller is None:
        ratio = np.asarray(_stiffness(params, cond_flat, f_flat))
        order = np.argsort(ratio, kind="stable")
        stiff = ratio[order] > STIFF_THRESHOLD
        groups = [(order[~stiff], "nonstiff"), (order[stiff], "stiff")]
    else:
        groups = [(np.arange(n), None)]
    idx_all, parts = [], []
    for idx, regime in groups:
        if idx.size == 0:
            continue
        cfg = config if regime is None else regime_config(config, regime)
        # One compiled chunk of `width` points per regime, called chunk by chunk (the last one padded with
        # its own last point): every data set, of any size, reuses the same few programs, and each chunk
        # costs what its stiffest member costs. Widths are powers of two up to batch_size.
        width = min(batch_size, 1 << int(np.ceil(np.log2(idx.size))))
        solve_chunk = compiled(_batch_impl, kind=kind, drive=drive, config=cfg, form=form, width=width)
        for start in range(0, idx.size, width):
            sel = idx[start:start + width]
            padded = jnp.asarray(np.concatenate([sel, np.full(width - sel.size, sel[-1])]))
            out = solve_chunk(params, take_rows(cond_flat, padded), f_flat[padded])
            parts.append(jax.tree.map(lambda x, n=sel.size: x[:n], out))
        idx_all.append(idx)
    inverse = jnp.asarray(np.argsort(np.concatenate(idx_all)))
    ss = jax.tree.map(lambda *xs: jnp.concatenate(xs)[inverse].reshape(shape), *parts)
    return ss


def _batch_impl(params, cond, f, kind, drive, config, form, width) -> SteadyState:
    """jax.vmap of the steady state over `width` points (the width is part of the compile key)."""
    del width
    return jax.vmap(lambda c, fi: _steady_state_impl(params, c, fi, kind, drive, config, form))(cond, f)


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


def _loop_impl(params, cond, f, kind, drive, n, config: SolverConfig):
    check_model_drive(kind, drive)
    f = jnp.asarray(f, dtype=float)
    config = resolve_config(config)
    args = element_args(params, cond, f, kind)
    vf = vector_field(kind, drive)
    n_dyn, ext = N_DYN[drive], M_INDEX[drive]
    guess = initial_guess(params, cond, f, kind, drive, args)
    out = shoot(vf, args, guess, N_AUX, ext, config.replace(adjoint=dfx.RecursiveCheckpointAdjoint()))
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


def loop(params: STZParams, cond: Condition, f, *, kind: str = "nonlinear", drive: str = "stress", n: int = 256,
         config: SolverConfig | None = None, with_result: bool = False, **options):
    """One steady period of the element: (t [s], s [Pa], gamma [-], m [-]), n points from t = 0 to
    t = 2 pi / w inclusive (a closed loop). gpl is centred (gpl(t + T/2) = -gpl(t)). kind / config / options:
    as steady_state (method is always shooting). with_result=True appends the result code (0 ok)."""
    config = SolverConfig.from_options(config, **options)
    t, s, gamma, m, code = compiled(_loop_impl, kind=kind, drive=drive, n=n, config=config)(params, cond, f)
    if with_result:
        return t, s, gamma, m, code
    return t, s, gamma, m


__all__ = [
    "STIFF_THRESHOLD", "SolverConfig", "SteadyState", "check_result", "choose_config", "choose_regime",
    "choose_solver", "default_controller", "regime_config", "default_solver", "default_transient_periods", "loop",
    "regime_of", "rhs_per_step", "steady_state", "steady_state_batch",
]

