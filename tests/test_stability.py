"""Numerical stability of the element solves (issue: speed-vs-accuracy, item 3).

- an explicit solver on the stiff regime reports max_steps (finite placeholders, no NaN / inf), and the
  default solver choice (choose_solver / steady_state with solver=None) succeeds there;
- the saved outputs of the implicit default (Kvaerno5 + default_controller("stiff")) meet the stated
  tolerance at SaveAt points, which an unbounded step does not guarantee;
- implicit Euler with stzjax's controller for implicit solvers cannot step over periods of the forcing
  (dtmax bound), while an unbounded controller does (its trapezoidal error estimate vanishes over a period);
- float32 is refused with a clear error;
- extreme parameters (chi near 0, chi1 = 0, f = 0, p0 at the prior's +-3 sd) give finite values and gradients.

Few, small compiled functions (compile time dominates); the failing explicit solve has max_steps = 64.
"""

from __future__ import annotations

import math

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stzjax
from stzjax import closed_form as cf
from stzjax.element import element_args, stiffness_ratio, vector_field
from stzjax.results import Result
from stzjax.solve import (
    STIFF_THRESHOLD,
    choose_regime,
    choose_solver,
    default_controller,
    default_solver,
    steady_state,
)

P = stzjax.STZParams()
P_REF = 0.141e6
W = float(stzjax.reconstructed_condition("S", P_REF).omega)


def cond(ratio):
    return stzjax.reconstructed_condition("S", P_REF, alpha=ratio * W)


STIFF = cond(300.0)  # alpha/w = 300; at f = 1e-4 stiffness_ratio = alpha cosh(x_hat) / w = 1081
F_STIFF = jnp.asarray(1e-4)
# independent reference (benchmarks/work_precision.py: scipy DOP853 shooting at rtol 1e-13, cross-checked
# with Radau and diffrax Dopri8 to < 1e-11): nonlinear, stress drive, S, p = 0.141 MPa, alpha/w = 300, f = 1e-4
REF_STIFF = dict(modulus_ratio=0.7994590756992637, m_hat=0.9607240871391295)


def rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1.0)


# ----------------------------------------------------------------------------- stiff regime
def test_explicit_solver_on_stiff_regime_reports_max_steps():
    assert float(stiffness_ratio(P, STIFF, F_STIFF)) > STIFF_THRESHOLD
    ss = steady_state(P, STIFF, F_STIFF, solver=dfx.Tsit5(), max_steps=64)
    assert int(ss.result) == Result.MAX_STEPS
    for name in ("modulus_ratio", "storage", "loss", "tan_delta", "m_hat", "dissipation"):
        assert np.isfinite(float(getattr(ss, name))), name


def test_default_choice_on_stiff_regime(monkeypatch):
    """steady_state(solver=None) with concrete inputs passes choose_solver's stiff pair to the compiled
    solve (the solve itself, and its accuracy against the independent reference, is checked in
    test_extreme_parameters_finite_values_and_gradients, which shares that compiled function)."""
    assert choose_regime(P, STIFF, F_STIFF) == "stiff"
    assert choose_regime(P, cond(3.0), F_STIFF) == "nonstiff"
    solver, ctrl = choose_solver(P, STIFF, F_STIFF)
    assert isinstance(solver, dfx.AbstractImplicitSolver) and float(ctrl.dtmax) <= 1.0 / 64
    seen = {}
    monkeypatch.setattr(stzjax.solve, "compiled", lambda impl, kind, drive, config, form: (
        lambda *a: seen.update(config=config)))
    steady_state(P, STIFF, F_STIFF)
    assert type(seen["config"].solver) is type(solver) and seen["config"].controller.dtmax == ctrl.dtmax
    steady_state(P, cond(3.0), F_STIFF)
    assert type(seen["config"].solver) is type(default_solver("nonstiff"))
    with pytest.raises(TypeError, match="concrete"):
        jax.jit(lambda c: choose_regime(P, c, F_STIFF))(STIFF)


# ----------------------------------------------------------------------------- saved outputs, aliasing
VF_LIN = vector_field("linear", "stress")


def _linear_exact(args, tau):
    """Steady linear stress-driven u(tau) = m / m_scale: dm/dtau = a (x_hat sin 2 pi tau - m)."""
    a, x = args.a, args.x_hat
    A = a**2 * x / (4 * math.pi**2 + a**2)
    B = -2 * math.pi * a * x / (4 * math.pi**2 + a**2)
    return (A * jnp.sin(2 * math.pi * tau) + B * jnp.cos(2 * math.pi * tau)) / args.m_scale


@eqx.filter_jit
def _saved(solver, controller, args, y0, t1, ts):
    sol = dfx.diffeqsolve(dfx.ODETerm(VF_LIN), solver, 0.0, t1, None, y0, args, saveat=dfx.SaveAt(ts=ts),
                          stepsize_controller=controller, max_steps=100_000, throw=False)
    return sol.ys[:, 0], sol.stats["num_accepted_steps"], sol.result == dfx.RESULTS.successful


@eqx.filter_jit
def _steps(solver, controller, args, y0, t0, t1, dt0):
    sol = dfx.diffeqsolve(dfx.ODETerm(VF_LIN), solver, t0, t1, dt0, y0, args, saveat=dfx.SaveAt(steps=True),
                          stepsize_controller=controller, max_steps=4096, throw=False)
    return sol.ts, sol.ys[:, 0], sol.result == dfx.RESULTS.successful


def test_implicit_saved_outputs_meet_tolerance():
    rtol = 1e-6
    args = element_args(P, STIFF, F_STIFF, "linear")
    y0 = jnp.array([_linear_exact(args, 0.0), 0.0, 0.0, 0.0])
    ts = jnp.linspace(0.0, 1.0, 97)
    exact = _linear_exact(args, ts)
    scale = float(jnp.max(jnp.abs(exact)))
    us, _, ok = _saved(default_solver("stiff"), default_controller("stiff", rtol, 1e-2 * rtol), args, y0, 1.0, ts)
    assert bool(ok)
    err = float(jnp.max(jnp.abs(us - exact))) / scale
    # the claim under test is the solver's promise (saved outputs within a small multiple of rtol), so the bound stays
    # 10 rtol: achieved 2.6e-6 = 2.6 rtol (3.9x inside)
    assert err < 10 * rtol, err
    # an unbounded step (plain PID) interpolates between long steps: its SaveAt error is not controlled (achieved
    # 5.5e-6, 2.1x the bounded one's; an inequality)
    us_free, _, ok = _saved(default_solver("stiff"), dfx.PIDController(rtol=rtol, atol=1e-2 * rtol), args, y0, 1.0, ts)
    assert bool(ok)
    assert float(jnp.max(jnp.abs(us_free - exact))) / scale > err


def test_implicit_euler_cannot_alias_the_forcing():
    args = element_args(P, cond(0.05), F_STIFF, "linear")
    # start on the steady orbit at the maximum of u (du/dtau = 0)
    a, x = float(args.a), float(args.x_hat)
    A, B = a**2 * x / (4 * math.pi**2 + a**2), -2 * math.pi * a * x / (4 * math.pi**2 + a**2)
    t0 = (math.atan2(A, B) / (2 * math.pi)) % 1.0
    t0 = t0 if A * math.sin(2 * math.pi * t0) + B * math.cos(2 * math.pi * t0) > 0 else (t0 + 0.5) % 1.0
    y0 = jnp.array([_linear_exact(args, t0), 0.0, 0.0, 0.0])
    n_periods = 20.0
    solver = dfx.ImplicitEuler()
    # the pitfall: the trapezoidal error estimate 0.5 (k1 - k0) vanishes over a whole period of the forcing
    # (k0 = dt f(t0, y0) = 0 here and y1 = y0 after a period), so a first step of one period is accepted,
    # and so are the ever longer ones after it: "successful", and blind to the forcing
    ts, _, ok = _steps(solver, dfx.PIDController(rtol=1e-3, atol=1e-5), args, y0, t0, t0 + n_periods, 1.0)
    dt = np.diff(np.asarray(ts)[np.isfinite(np.asarray(ts))])
    assert bool(ok) and dt.max() >= 1.0, dt.max()
    # stzjax's controller for implicit solvers (steady_state picks it for any implicit solver)
    ctrl = default_controller("stiff", 1e-3, 1e-5)
    ts, us, ok = _steps(solver, ctrl, args, y0, t0, t0 + n_periods, 1.0)
    ts, us = np.asarray(ts), np.asarray(us)
    keep = np.isfinite(ts)
    ts, us = ts[keep], us[keep]
    assert bool(ok)
    # an inequality (1e-12: rounding of the step sum); achieved max step 0.0124
    assert np.diff(ts).max() <= 1.0 / 64 + 1e-12
    exact = np.asarray(_linear_exact(args, jnp.asarray(ts)))
    # first order, bounded steps (dt <= 1/64): follows the forcing to ~6 % of the amplitude (no aliasing). Achieved
    # 0.064: implicit Euler's own first-order error at these steps (deterministic; an aliased solve is O(1) off),
    # so the bound 0.1 (1.6x) separates the two and cannot be tightened meaningfully
    assert np.max(np.abs(us - exact)) < 0.1 * np.max(np.abs(exact))


# ----------------------------------------------------------------------------- float32
def test_float32_is_refused():
    c = cond(3.0)
    with pytest.raises(TypeError, match="float64"):
        steady_state(P, c, jnp.asarray(1e-4, dtype=jnp.float32))
    c32 = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float32), c)
    with pytest.raises(TypeError, match="float64"):
        steady_state(P, c32, 1e-4)
    with jax.enable_x64(False):
        with pytest.raises(TypeError, match="jax_enable_x64"):
            steady_state(P, c, 1e-4)
    # the forward dispatcher, every model (the calibration's and the scenes' path), says so too: never float32 results
    from stzjax.forward import observables
    from stzjax.precision import PrecisionError

    for model in ("closed", "nonlinear"):
        with jax.enable_x64(False):
            with pytest.raises(PrecisionError, match="stzjax.forward .*jax_enable_x64"):
                observables(P, c, 1e-4, model=model)
        with pytest.raises(PrecisionError, match="float32"):
            observables(P, c32, 1e-4, model=model)
    # and chi(t): the averaged and resolved histories and the per-level solution of the series and the holds
    from stzjax import chi_dynamics as cd

    drive = cd.staircase(np.array([1e-5, 3e-5]), 100.0)
    with jax.enable_x64(False):
        with pytest.raises(PrecisionError, match="averaged_history.*jax_enable_x64"):
            cd.averaged_history(P, c, drive, np.array([50.0, 150.0]))
        with pytest.raises(PrecisionError, match="resolved_history.*jax_enable_x64"):
            cd.resolved_history(P, c, drive, np.array([50.0, 150.0]))
        with pytest.raises(PrecisionError, match="region_chi.*jax_enable_x64"):
            cd.held_levels(P, c, cd.ChiLaw(), np.array([1e-5, 3e-5]), 100.0)
    with pytest.raises(PrecisionError, match="float32"):
        cd.averaged_history(P, c32, drive, np.array([50.0, 150.0]))


def test_unknown_solver_option_names_the_options():
    """A misspelt option, or the forward-model word `model` where the element's `kind` is meant, is refused
    before anything is compiled, naming the option and the valid ones."""
    with pytest.raises(TypeError, match=r"\['rtl'\].*'rtol'"):
        steady_state(P, cond(3.0), 1e-4, rtl=1e-8)
    with pytest.raises(TypeError, match="keyword `kind`, not `model`"):
        steady_state(P, cond(3.0), 1e-4, model="linear")


# ----------------------------------------------------------------------------- extreme parameters
EXTREME = [  # (name, params, alpha/w, f)
    ("chi1 = 0", eqx.tree_at(lambda q: q.chi1_S, P, 0.0), 3.0, 1e-4),
    ("f = 0", P, 3.0, 0.0),
    ("log10 p0 = 22 (prior -3 sd)", eqx.tree_at(lambda q: q.log10_p0, P, 22.0), 3.0, 1e-4),
    ("log10 p0 = 40 (prior +3 sd)", eqx.tree_at(lambda q: q.log10_p0, P, 40.0), 3.0, 1e-4),
    ("chi near 0: chi0 = 0.03 (prior low bound), chi1 = 0",
     eqx.tree_at(lambda q: (q.chi0, q.chi1_S), P, (0.03, 0.0)), 3.0, 1e-4),
    ("chi0 = 0.03, alpha/w = 0.05", eqx.tree_at(lambda q: q.chi0, P, 0.03), 0.05, 1e-4),
    ("stiff reference point (alpha/w = 300)", P, 300.0, 1e-4),
]
# Below the prior (chi0 = 0.01: x_hat ~ 16, stiffness ~1e7, m a near square wave) even Kvaerno5 needs more
# than max_steps at rtol 1e-10; the result is then flagged (Result.MAX_STEPS) with finite placeholders.


def _as_arrays(tree):
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=float), tree)


def _value_and_grad(solver, controller):
    def obs(params, c, f):
        ss = steady_state(params, c, f, solver=solver, controller=controller)
        return ss.modulus_ratio + ss.m_hat, ss

    return jax.jit(jax.vmap(jax.value_and_grad(obs, has_aux=True)))


@pytest.mark.long  # compiles its own calibration or solves (20-100 s on a cold JAX cache): `make examples` (CI)
def test_extreme_parameters_finite_values_and_gradients():
    params = [_as_arrays(e[1]) for e in EXTREME]
    conds = [_as_arrays(cond(e[2])) for e in EXTREME]
    fs = [jnp.asarray(e[3]) for e in EXTREME]
    regimes = [choose_regime(p, c, f) for p, c, f in zip(params, conds, fs)]
    assert regimes == ["nonstiff"] * (len(EXTREME) - 1) + ["stiff"], regimes
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    for regime in ("nonstiff", "stiff"):
        idx = [i for i, r in enumerate(regimes) if r == regime]
        solver, ctrl = default_solver(regime), default_controller(regime)
        (_, ss), g = _value_and_grad(solver, ctrl)(stack([params[i] for i in idx]), stack([conds[i] for i in idx]),
                                                    jnp.stack([fs[i] for i in idx]))
        names = [EXTREME[i][0] for i in idx]
        assert np.all(np.asarray(ss.result) == Result.OK), list(zip(names, np.asarray(ss.result)))
        for name in ("modulus_ratio", "m_hat", "loss", "dissipation"):
            assert np.all(np.isfinite(getattr(ss, name))), name
        for leaf in jax.tree.leaves(g):
            assert np.all(np.isfinite(leaf)), names
        if regime == "nonstiff":
            # the f = 0 point is the linear limit: modulus ratio from the closed form at f -> 0
            k = names.index("f = 0")
            c0 = jax.tree.map(lambda x: x[k], stack([conds[i] for i in idx]))
            # achieved 2.6e-14; tol 2e-13 (8x; was 1e-8)
            assert rel(ss.modulus_ratio[k], cf.modulus_ratio(P, c0, 0.0)) < 2e-13
            # chi -> 0: few STZs (exp(-1/chi) = 3e-15), almost no softening: 1 - modulus_ratio is the physics'
            # 1.2e-10 here (a magnitude); bound 1e-9 (8x; was 1e-6)
            k = names.index("chi near 0: chi0 = 0.03 (prior low bound), chi1 = 0")
            assert abs(float(ss.modulus_ratio[k]) - 1.0) < 1e-9
        else:
            # the default stiff choice meets the independent reference on the stiff regime
            k = names.index("stiff reference point (alpha/w = 300)")
            # achieved 4.4e-16 (modulus ratio), 1.9e-13 (m_hat); tol 1e-12 (5x on m_hat; was 1e-8). The reference's
            # own cross-checks agree to < 1e-11, so this is about as tight as it can stay meaningful
            assert rel(ss.modulus_ratio[k], REF_STIFF["modulus_ratio"]) < 1e-12
            assert rel(ss.m_hat[k], REF_STIFF["m_hat"]) < 1e-12


def test_importing_stzjax_changes_no_process_setting():
    """`import stzjax` (and its public names) leaves float64 and equinox's error mode alone; stzjax.configure() is
    the one explicit switch, and reports what it set (a fresh process: this one is configured by conftest)."""
    import subprocess
    import sys

    code = ("import os, sys, jax; import stzjax; stzjax.STZParams; "
            "print(jax.config.read('jax_enable_x64'), os.environ.get('EQX_ON_ERROR'), 'equinox' in sys.modules); "
            "print(stzjax.configure()['jax_enable_x64'], jax.numpy.ones(1).dtype)")
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("EQX_ON_ERROR", "JAX_ENABLE_X64")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    before, after = out.stdout.split("\n")[:2]
    assert before.split()[:2] == ["False", "None"], before
    assert after == "True float64", after


_RELEASE_CHECK = """
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
from stzjax.jit import map_share, release_compiled_code
def n_maps():
    with open("/proc/self/maps", "rb") as f:
        return sum(1 for _ in f)
if map_share() is None:
    print("no cap"); raise SystemExit
fns = [jax.jit(lambda x, k=k: (jnp.sin(x) * k).sum()) for k in range(20)]
first = [float(f(jnp.ones(3))) for f in fns]
kept = release_compiled_code(threshold=1.0)
before = n_maps()
released = release_compiled_code(threshold=0.0)
print(kept, released, before - n_maps(), [float(f(jnp.ones(3))) for f in fns] == first)
"""


def test_release_compiled_code_frees_the_maps_of_compiled_code():
    """The guard against the kernel's memory-map cap (stzjax.jit.release_compiled_code, called by every
    run_calibration): below its threshold it does nothing; above it, JAX's caches are cleared, so the memory maps
    that 20 small executables hold (about 6 each here) are returned, and the functions still give the same values
    when called again. Unfreed, one calibration's maps (~2800) made the 23rd calibration in a process die. In a
    fresh process: clearing this one's caches would make the tests after it recompile."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _RELEASE_CHECK], capture_output=True, text=True, timeout=120,
                         env={**__import__("os").environ, "STZJAX_CACHE_DIR": "off"})
    assert out.returncode == 0, out.stderr[-2000:]
    if out.stdout.strip() == "no cap":
        pytest.skip("this system has no per-process memory-map cap to guard")
    kept, released, freed, same = out.stdout.split()
    assert (kept, released, same) == ("False", "True", "True"), out.stdout
    assert int(freed) >= 20, out.stdout
