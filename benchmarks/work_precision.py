"""Work-precision study of the driven STZ element: diffrax solvers vs scipy peers, the periodic
steady-state (shooting) path vs the plain transient, and the cost of gradients.

    .venv/bin/python benchmarks/work_precision.py [--quick] [--out benchmarks/results]

Problem: the stress-driven S-wave element (linear and nonlinear, p = 0.141 MPa, reconstruction's v0),
alpha/w = 0.05, 3 and 300 (stiff: alpha cosh(x_hat) / w = 300 .. 1100), f = 1e-5 and 1e-4 (--quick: 1e-4).

1. Integrators ("one steady period"). Task, identical for every method: from the periodic steady
   initial state y0 = [u*, 0, 0, 0] (u = m / m_scale, computed once per problem by half-period shooting
   with scipy DOP853 at rtol 1e-13), integrate the nondimensional element (time in periods, state
   [u, g, Qc, Qs], element.py) over one period, stopping exactly at the reference time t* of the maximum
   of m (diffrax: ClipStepSizeController step_ts; scipy: two solve_ivp calls [0, t*], [t*, 1]).
   Observables: modulus ratio = 1 / (1 + Qc(1) / pi) and m_hat = m(t*). Tolerances rtol in 1e-3 .. 1e-12,
   atol = 1e-2 rtol (the package's default ratio), the same for every method. diffrax: rtol/atol are
   traced (one compile per solver, reported separately); scipy: the same equations in numpy with the
   analytic Jacobian for the implicit methods. Reference: DOP853 at rtol 1e-13, cross-checked against
   diffrax Dopri8 at rtol 1e-13 (and scipy Radau 1e-13) from the same y0; the spread is in the JSON.
   Error = max(rel. error of the modulus ratio, rel. error of m_hat). Time = median of repeated
   calls after a warm-up, block_until_ready. RHS evaluations: scipy nfev (+ njev); diffrax nominal
   steps x stages (solve.rhs_per_step; an implicit solver's Newton iterations are not counted).
2. Steady state vs transient: stzjax.steady_state(method="shooting" | "transient") end to end
   (Newton iterations included), nonlinear, with the default solver of the regime and a traced rtol,
   against the same reference; plus scipy LSODA on the plain transient (the same number of periods).
3. Gradients: the Jacobian of (modulus ratio, m_hat) w.r.t. 6 parameters (chi0, chi1_S, chi1_P,
   log10 p0, log alpha, epsM) per point: shooting + reverse mode (implicit-function theorem),
   shooting + forward mode (diffrax.ForwardMode), transient + reverse (through the solver),
   transient + forward, and central finite differences (12 forward solves); cost per gradient and its
   ratio to one forward solve.

Outputs in --out: work_precision.json (every point), work_precision_linear.png and
work_precision_nonlinear.png (log error vs log time, one panel per regime), work_precision_paths.png
(steady state vs transient), and a printed table: per regime, the fastest method reaching a relative
error 1e-6 and the ratio of the stzjax default to the best scipy method there.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from scipy.integrate import solve_ivp

import stzjax
from stzjax import solve
from stzjax.element import element_args, initial_guess, stiffness_ratio, vector_field

P_REF = 0.141e6
REGIMES = (0.05, 3.0, 300.0)
TARGET = 1e-6
ATOL_FACTOR = 1e-2
MAX_STEPS = 16_384
REF_RTOL = 1e-13

PARAMS = stzjax.STZParams()
PARAMS_ARR = jax.tree.map(lambda x: jnp.asarray(x, dtype=float), PARAMS)


def condition(ratio):
    w = float(stzjax.reconstructed_condition("S", P_REF).omega)
    c = stzjax.reconstructed_condition("S", P_REF, alpha=ratio * w)
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=float), c)


# ============================================================================ numpy element (scipy peers)
class NumpyElement:
    """The nondimensional stress-driven element of element.py, written again in numpy/math from the model
    card (coefficients computed independently and checked against element_args)."""

    def __init__(self, ratio, f, model):
        c = condition(ratio)
        p, mu0, w, alpha = (float(v) for v in (c.p, c.modulus0, c.omega, c.alpha))
        eps0, epsZ, chi0, chi1 = 1.5, 0.5, 0.065, 0.02
        chi = chi0 + chi1 * math.tanh((2.2e31 / p) ** (1 / 6) * f)
        Om, s_hat = eps0 / (epsZ * p), mu0 * f
        self.a = 2 * math.pi * alpha / w
        self.x_hat = Om * s_hat / chi
        self.K = 2.0 * eps0 * math.exp(-1.0 / chi) / f
        self.r0 = s_hat / (0.5 * p)
        m_lin = self.x_hat * alpha / math.hypot(alpha, w)
        self.m_scale = m_lin if model == "linear" else m_lin / math.sqrt(1 + m_lin**2)
        self.nonlinear = model == "nonlinear"
        ea = element_args(PARAMS, c, f, model)
        for k in ("a", "x_hat", "K", "r0", "m_scale"):
            assert abs(getattr(self, k) / float(getattr(ea, k)) - 1) < 1e-12, k
        self.args = ea

    def rhs(self, t, y):
        c, s = math.cos(2 * math.pi * t), math.sin(2 * math.pi * t)
        m = self.m_scale * y[0]
        x = self.x_hat * s
        if self.nonlinear:
            h = math.sinh(x) - m * math.cosh(x)
            dm = h * (1.0 - m * self.r0 * s)
        else:
            h = x - m
            dm = h
        dg = self.a * self.K * h
        return np.array([self.a * dm / self.m_scale, dg, dg * c, dg * s])

    def jac(self, t, y):
        c, s = math.cos(2 * math.pi * t), math.sin(2 * math.pi * t)
        m = self.m_scale * y[0]
        x = self.x_hat * s
        if self.nonlinear:
            ch = math.cosh(x)
            h = math.sinh(x) - m * ch
            ddm = -ch * (1 - m * self.r0 * s) - h * self.r0 * s  # d(dm)/dm
            dh = -ch
        else:
            ddm, dh = -1.0, -1.0
        J = np.zeros((4, 4))
        J[0, 0] = self.a * ddm
        dg = self.a * self.K * dh * self.m_scale
        J[1, 0], J[2, 0], J[3, 0] = dg, dg * c, dg * s
        return J


IMPLICIT_SCIPY = ("Radau", "BDF", "LSODA")


def scipy_solve(el, method, y0, t0, t1, rtol, atol, **kw):
    jac = {"jac": el.jac} if method in IMPLICIT_SCIPY else {}
    return solve_ivp(el.rhs, (t0, t1), y0, method=method, rtol=rtol, atol=atol, **jac, **kw)


def scipy_period(el, method, u0, tstar, rtol, atol):
    """One period from [u0, 0, 0, 0], stepping exactly to tstar. Returns (ratio, m_hat, nfev, ok)."""
    a = scipy_solve(el, method, np.array([u0, 0.0, 0.0, 0.0]), 0.0, tstar, rtol, atol)
    b = scipy_solve(el, method, a.y[:, -1], tstar, 1.0, rtol, atol)
    nfev = a.nfev + b.nfev + getattr(a, "njev", 0) + getattr(b, "njev", 0)
    qc = b.y[2, -1]
    return 1.0 / (1.0 + qc / math.pi), el.m_scale * a.y[0, -1], int(nfev), bool(a.success and b.success)


def reference(el, ratio, f, model, radau=True):
    """Periodic steady state by scalar half-period shooting (DOP853, rtol 1e-13), t* and the observables;
    cross-checked with scipy Radau and diffrax Dopri8 from the same start."""
    rt, at = REF_RTOL, 1e-15

    def resid(u0):
        s = scipy_solve(el, "DOP853", np.array([u0, 0, 0, 0.0]), 0.0, 0.5, rt, at)
        return s.y[0, -1] + u0

    u = float(initial_guess(PARAMS, condition(ratio), f, model, "stress", el.args)[0])
    # secant iteration (the residual's slope is in (1, 2): the half-period map contracts)
    u_prev, r_prev = u * 1.01 + 1e-3, resid(u * 1.01 + 1e-3)
    r = resid(u)
    for _ in range(40):
        if r == r_prev:
            break
        u_new = u - r * (u - u_prev) / (r - r_prev)
        u_prev, r_prev = u, r
        u, r = u_new, resid(u_new)
        if abs(u - u_prev) < 1e-15 * max(1.0, abs(u)):
            break
    full = scipy_solve(el, "DOP853", np.array([u, 0, 0, 0.0]), 0.0, 1.0, rt, at, dense_output=True)
    ts = np.linspace(0.0, 1.0, 4001)
    us = full.sol(ts)[0]
    i = int(np.argmax(us))
    from scipy.optimize import brentq

    du = lambda t: el.rhs(t, full.sol(t))[0]  # noqa: E731
    tstar = brentq(du, ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)], xtol=1e-15)
    ratio_ref, m_ref, _, ok = scipy_period(el, "DOP853", u, tstar, rt, at)
    assert ok
    rad = scipy_period(el, "Radau", u, tstar, rt, at) if radau else (None, None)
    return dict(u0=u, tstar=tstar, residual=abs(r), ratio=ratio_ref, m_hat=m_ref,
                radau_ratio=rad[0], radau_m_hat=rad[1])


# ============================================================================ diffrax one-period runner
def _vf_pair():
    nl, lin = vector_field("nonlinear", "stress"), vector_field("linear", "stress")

    def vf(t, y, args):
        ea, is_nl = args
        return jax.lax.cond(is_nl, nl, lin, t, y, ea)

    def vf_implicit(t, y, args):  # IMEX split: the dynamic state u implicit, the quadratures explicit
        d = vf(t, y, args)
        return d.at[1:].set(0.0)

    def vf_explicit(t, y, args):
        d = vf(t, y, args)
        return d.at[0].set(0.0)

    return vf, vf_explicit, vf_implicit


VF, VF_EX, VF_IM = _vf_pair()


def make_period(solver):
    imex = isinstance(solver, (dfx.KenCarp3, dfx.KenCarp4, dfx.KenCarp5))
    term = dfx.MultiTerm(dfx.ODETerm(VF_EX), dfx.ODETerm(VF_IM)) if imex else dfx.ODETerm(VF)

    @jax.jit
    def run(y0, ea, is_nl, rtol, atol, tstar, pcoeff, icoeff, dtmax):
        pid = dfx.PIDController(rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff, dtmax=dtmax)
        ctrl = dfx.ClipStepSizeController(pid, step_ts=tstar[None])
        sol = dfx.diffeqsolve(term, solver, 0.0, 1.0, None, y0, (ea, is_nl),
                              saveat=dfx.SaveAt(ts=jnp.stack([tstar, jnp.asarray(1.0)])),
                              stepsize_controller=ctrl, max_steps=MAX_STEPS, throw=False)
        return sol.ys, sol.stats["num_steps"], sol.result == dfx.RESULTS.successful
    return run


PLAIN = (0.0, 1.0, 1e30)  # I-controller, no step bound (diffrax's PIDController default)
STIFF_DEFAULT = (0.3, 0.4, 1.0 / 64)  # solve.default_controller("stiff")

# name -> (solver, controller coefficients). The production defaults are marked [stzjax ...].
CHORD = dfx.with_stepsize_controller_tols(optx.Chord)()  # root finder, tolerances from the controller
DIFFRAX_METHODS = {
    "Tsit5": (dfx.Tsit5(), PLAIN),
    "Dopri5": (dfx.Dopri5(), PLAIN),
    "Dopri8 [stzjax nonstiff default]": (solve.default_solver("nonstiff"), PLAIN),
    "Bosh3": (dfx.Bosh3(), PLAIN),
    "Kvaerno3 (Chord)": (dfx.Kvaerno3(root_finder=CHORD), PLAIN),
    "Kvaerno5 (Chord)": (dfx.Kvaerno5(root_finder=CHORD), PLAIN),
    "Kvaerno5 (diffrax default VeryChord)": (dfx.Kvaerno5(), PLAIN),
    "Kvaerno5 [stzjax stiff default: Chord, PI, dtmax 1/64]": (solve.default_solver("stiff"), STIFF_DEFAULT),
    "KenCarp4 (IMEX: u implicit, Chord)": (dfx.KenCarp4(root_finder=CHORD), PLAIN),
}
SCIPY_METHODS = ("RK45", "DOP853", "Radau", "LSODA")
STAGES = {"KenCarp4": 6}


def timed(fn, reps, warm=True):
    """(last output, compile-or-first-call seconds, median seconds over reps)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn()) if warm else None
    first = time.perf_counter() - t0
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return out, first, statistics.median(ts)


def rel(a, b):
    return abs(float(a) / float(b) - 1.0)


# ============================================================================ 1. integrators
def integrator_study(problems, rtols, reps, reps_scipy):
    points = []
    for name, (solver, ctrl) in DIFFRAX_METHODS.items():
        run = make_period(solver)
        stages = STAGES.get(type(solver).__name__, solve.rhs_per_step(solver))
        compiled, compile_first = False, None
        for (model, ratio, f), pr in problems.items():
            ea, ref = pr["el"].args, pr["ref"]
            y0 = jnp.array([ref["u0"], 0.0, 0.0, 0.0])
            for rtol in rtols:
                a = (y0, ea, jnp.asarray(model == "nonlinear"), jnp.asarray(rtol), jnp.asarray(ATOL_FACTOR * rtol),
                     jnp.asarray(ref["tstar"]), *(jnp.asarray(c) for c in ctrl))
                t0 = time.perf_counter()
                out = jax.block_until_ready(run(*a))
                first = time.perf_counter() - t0
                ys, steps, ok = out
                # expensive points (stiff regime with an explicit method) get fewer repeats
                n = reps if first < 0.2 or not compiled else max(2, reps // 2)
                if bool(ok):
                    _, _, t = timed(lambda: run(*a), n, warm=False)
                else:  # a failed solve (max_steps) is not repeated
                    t = first if compiled else float("nan")
                compile_s = first if not compiled else None
                compile_first = first if not compiled else compile_first
                compiled = True
                ok = bool(ok)
                rr = 1.0 / (1.0 + float(ys[1, 2]) / math.pi)
                mh = float(ea.m_scale) * float(ys[0, 0])
                points.append(dict(section="integrator", library="diffrax", method=name, model=model,
                                   alpha_over_w=ratio, f=f, rtol=rtol, atol=ATOL_FACTOR * rtol,
                                   error_ratio=rel(rr, ref["ratio"]) if ok else None,
                                   error_mhat=rel(mh, ref["m_hat"]) if ok else None,
                                   time_s=t, compile_s=compile_s, n_rhs=int(steps) * stages, n_steps=int(steps),
                                   result="ok" if ok else "failed (max_steps or solver failure)"))
        print(f"  diffrax {name:<50} compile {compile_first:.1f} s", flush=True)
    for name in SCIPY_METHODS:
        t_all = time.perf_counter()
        for (model, ratio, f), pr in problems.items():
            el, ref = pr["el"], pr["ref"]
            for rtol in rtols:
                call = lambda: scipy_period(el, name, ref["u0"], ref["tstar"], rtol, ATOL_FACTOR * rtol)  # noqa: E731
                t0 = time.perf_counter()
                out = call()
                first = time.perf_counter() - t0
                n = reps_scipy if first < 0.3 else max(2, reps_scipy // 2)
                out, _, t = timed(call, n, warm=False)
                rr, mh, nfev, ok = out
                points.append(dict(section="integrator", library="scipy", method=f"scipy {name}", model=model,
                                   alpha_over_w=ratio, f=f, rtol=rtol, atol=ATOL_FACTOR * rtol,
                                   error_ratio=rel(rr, ref["ratio"]) if ok else None,
                                   error_mhat=rel(mh, ref["m_hat"]) if ok else None,
                                   time_s=t, compile_s=None, n_rhs=nfev, n_steps=None,
                                   result="ok" if ok else "failed"))
        print(f"  scipy {name:<8} {time.perf_counter() - t_all:.1f} s", flush=True)
    for p in points:
        p["error"] = None if p["error_ratio"] is None else max(p["error_ratio"], p["error_mhat"])
    return points


# ============================================================================ 2. steady state vs transient
def default_method_name(regime):
    return "Kvaerno5 [stzjax stiff default: Chord, PI, dtmax 1/64]" if regime == "stiff" else "Dopri8 [stzjax nonstiff default]"


def regime_of(ratio, f):
    choose = getattr(solve, "choose_regime", None)
    if choose is not None:
        return choose(PARAMS, condition(ratio), f)
    return "nonstiff"


def path_functions(regime):
    solver = solve.default_solver(regime)

    def ss(c, f, rtol, method):
        ctrl = solve.default_controller(regime, rtol, ATOL_FACTOR * rtol)
        out = solve.steady_state(PARAMS_ARR, c, f, model="nonlinear", method=method, solver=solver,
                                 controller=ctrl)
        return out.modulus_ratio, out.m_hat, out.n_rhs, out.result

    return {m: jax.jit(lambda c, f, r, m=m: ss(c, f, r, m)) for m in ("shooting", "transient")}


def scipy_transient(el, n_periods, rtol, atol, method="LSODA"):
    """Plain transient from m = 0 for n_periods, then one period (stepping to t*): same observables."""
    a = scipy_solve(el, method, np.zeros(4), 0.0, float(n_periods), rtol, atol)
    return a


def paths_study(problems, rtols, reps, reps_scipy):
    points = []
    fns = {}
    for (model, ratio, f), pr in problems.items():
        if model != "nonlinear":
            continue
        regime = regime_of(ratio, f)
        if regime not in fns:
            fns[regime] = path_functions(regime)
        c, ref, el = condition(ratio), pr["ref"], pr["el"]
        for method, fn in fns[regime].items():
            for rtol in rtols:
                a = (c, jnp.asarray(f), jnp.asarray(rtol))
                out, first, t = timed(lambda: fn(*a), reps)
                rr, mh, nrhs, code = (np.asarray(x) for x in out)
                ok = int(code) == 0
                points.append(dict(section="paths", library="stzjax", method=f"steady_state({method})",
                                   solver=type(solve.default_solver(regime)).__name__, model=model,
                                   alpha_over_w=ratio, f=f, rtol=rtol, atol=ATOL_FACTOR * rtol,
                                   error_ratio=rel(rr, ref["ratio"]), error_mhat=rel(mh, ref["m_hat"]),
                                   time_s=t, first_call_s=first, n_rhs=int(nrhs),
                                   result=solve.describe_result(int(code)) if not ok else "ok"))
        # scipy peer: LSODA plain transient (same number of periods as steady_state's transient), then the
        # steady period observables from the final state (one period, stepping to t*)
        n_per = int(solve.default_transient_periods(c))
        for rtol in rtols:
            def call(rtol=rtol):
                a = scipy_transient(el, n_per, rtol, ATOL_FACTOR * rtol)
                rr, mh, nf, ok = scipy_period(el, "LSODA", a.y[0, -1], ref["tstar"], rtol, ATOL_FACTOR * rtol)
                return rr, mh, nf + a.nfev + a.njev, ok and a.success
            t0 = time.perf_counter()
            call()
            first = time.perf_counter() - t0
            out, _, t = timed(call, reps_scipy if first < 0.5 else 2, warm=False)
            rr, mh, nf, ok = out
            points.append(dict(section="paths", library="scipy", method="scipy LSODA transient", solver="LSODA",
                               model=model, alpha_over_w=ratio, f=f, rtol=rtol, atol=ATOL_FACTOR * rtol,
                               error_ratio=rel(rr, ref["ratio"]), error_mhat=rel(mh, ref["m_hat"]), time_s=t,
                               first_call_s=None, n_rhs=int(nf), result="ok" if ok else "failed"))
    for p in points:
        p["error"] = max(p["error_ratio"], p["error_mhat"])
    return points


# ============================================================================ 3. gradients
THETA_NAMES = ("chi0", "chi1_S", "chi1_P", "log10_p0", "log_alpha", "epsM")
THETA0 = jnp.array([PARAMS.chi0, PARAMS.chi1_S, PARAMS.chi1_P, PARAMS.log10_p0, 0.0, PARAMS.epsM])
FD_STEP = np.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e3])


def observables(theta, c, f, method, regime, adjoint=None):
    params = eqx.tree_at(lambda q: (q.chi0, q.chi1_S, q.chi1_P, q.log10_p0, q.epsM), PARAMS_ARR,
                         (theta[0], theta[1], theta[2], theta[3], theta[5]))
    c = eqx.tree_at(lambda cc: cc.alpha, c, jnp.exp(jnp.log(c.alpha) + theta[4]))
    ss = solve.steady_state(params, c, f, model="nonlinear", method=method, solver=solve.default_solver(regime),
                            adjoint=adjoint)
    return jnp.stack([ss.modulus_ratio, ss.m_hat, ss.result.astype(float)])


def gradient_study(cases, reps, variants):
    points = []
    cache = {}
    for ratio, f in cases:
        regime = regime_of(ratio, f)
        c = condition(ratio)
        fa = jnp.asarray(f)
        key = regime
        if key not in cache:
            methods = ("shooting", "transient") if any(v.startswith("transient") for v in variants) else ("shooting",)
            fwd = {m: jax.jit(lambda th, c, f, m=m: observables(th, c, f, m, regime)) for m in methods}
            grads = {
                "shooting, reverse (implicit function)":
                    jax.jit(jax.jacrev(lambda th, c, f: observables(th, c, f, "shooting", regime)[:2])),
                "shooting, forward (ForwardMode)":
                    jax.jit(jax.jacfwd(lambda th, c, f: observables(th, c, f, "shooting", regime,
                                                                    dfx.ForwardMode())[:2])),
                "transient, reverse (through the solver)":
                    jax.jit(jax.jacrev(lambda th, c, f: observables(th, c, f, "transient", regime)[:2])),
                "transient, forward (ForwardMode)":
                    jax.jit(jax.jacfwd(lambda th, c, f: observables(th, c, f, "transient", regime,
                                                                    dfx.ForwardMode())[:2])),
            }
            cache[key] = (fwd, {k: v for k, v in grads.items() if k in variants})
        fwd, grads = cache[key]
        base = {}
        for m, fn in fwd.items():
            out, first, t = timed(lambda: fn(THETA0, c, fa), reps)
            assert int(out[2]) == 0, (ratio, f, m, out)
            base[m] = t
            points.append(dict(section="gradient", variant=f"{m}, forward solve only", alpha_over_w=ratio, f=f,
                               time_s=t, first_call_s=first, ratio_to_forward=1.0, regime=regime))
        jac_ref = None
        for name, fn in grads.items():
            jac, first, t = timed(lambda: fn(THETA0, c, fa), reps)
            jac = np.asarray(jac)
            if jac_ref is None:
                jac_ref = jac
            m = "shooting" if name.startswith("shooting") else "transient"
            scale = np.maximum(np.abs(jac_ref), 1e-300)
            points.append(dict(section="gradient", variant=name, alpha_over_w=ratio, f=f, time_s=t,
                               first_call_s=first, ratio_to_forward=t / base[m], regime=regime,
                               finite=bool(np.all(np.isfinite(jac))),
                               max_rel_diff_vs_shooting_reverse=float(np.max(np.abs(jac - jac_ref) / scale))))
        # central differences: 12 forward shooting solves (no compile beyond the forward function)
        def fd():
            cols = []
            for i in range(len(THETA0)):
                e = jnp.zeros(len(THETA0)).at[i].set(FD_STEP[i])
                hi, lo = fwd["shooting"](THETA0 + e, c, fa), fwd["shooting"](THETA0 - e, c, fa)
                cols.append((np.asarray(hi[:2]) - np.asarray(lo[:2])) / (2 * FD_STEP[i]))
            return np.stack(cols, axis=1)
        jac_fd, _, t = timed(fd, max(1, reps // 2))
        scale = np.maximum(np.abs(jac_ref), 1e-300)
        points.append(dict(section="gradient", variant="central differences (12 shooting solves)", alpha_over_w=ratio,
                           f=f, time_s=t, first_call_s=None, ratio_to_forward=t / base["shooting"], regime=regime,
                           finite=True, max_rel_diff_vs_shooting_reverse=float(np.max(np.abs(jac_fd - jac_ref) / scale))))
    return points


# ============================================================================ summary, charts
def fastest_at(points, target, method=None):
    """Cheapest ok point with error <= target, per method: {method: point}."""
    best = {}
    for p in points:
        if p.get("error") is None or p["error"] > target or (method and p["method"] != method):
            continue
        if p["method"] not in best or p["time_s"] < best[p["method"]]["time_s"]:
            best[p["method"]] = p
    return best


def default_name_for(ratio, f):
    return default_method_name(regime_of(ratio, f))


def summary_table(points, problems):
    rows = []
    for (model, ratio, f) in problems:
        pts = [p for p in points if p["model"] == model and p["alpha_over_w"] == ratio and p["f"] == f]
        best = fastest_at(pts, TARGET)
        if not best:
            continue
        win = min(best.values(), key=lambda p: p["time_s"])
        sp = [p for p in best.values() if p["library"] == "scipy"]
        best_sp = min(sp, key=lambda p: p["time_s"]) if sp else None
        dname = default_name_for(ratio, f)
        dflt = best.get(dname)
        rows.append(dict(model=model, alpha_over_w=ratio, f=f, fastest=win["method"], fastest_time_s=win["time_s"],
                         fastest_rtol=win["rtol"], default=dname,
                         default_time_s=dflt["time_s"] if dflt else None, default_rtol=dflt["rtol"] if dflt else None,
                         best_scipy=best_sp["method"] if best_sp else None,
                         best_scipy_time_s=best_sp["time_s"] if best_sp else None,
                         scipy_over_default=(best_sp["time_s"] / dflt["time_s"]) if (dflt and best_sp) else None,
                         default_over_fastest=(dflt["time_s"] / win["time_s"]) if dflt else None))
    return rows


def print_table(rows):
    print(f"\nfastest method reaching rel. error {TARGET:g} (max of modulus ratio and m_hat), one steady period:")
    h = (f"{'model':<10}{'a/w':>6}{'f':>7}  {'fastest':<34}{'us':>8}  {'stzjax default':<18}{'us':>8}"
         f"  {'best scipy':<14}{'us':>9}{'scipy/default':>14}")
    print(h)
    for r in rows:
        dn = r["default"].split(" [")[0]
        dt = f"{r['default_time_s'] * 1e6:8.0f}" if r["default_time_s"] else "       -"
        sr = f"{r['scipy_over_default']:14.1f}" if r["scipy_over_default"] else "             -"
        bs = f"{r['best_scipy_time_s'] * 1e6:9.0f}" if r["best_scipy_time_s"] else "        -"
        print(f"{r['model']:<10}{r['alpha_over_w']:>6g}{r['f']:>7.0e}  {r['fastest'].split(' [')[0]:<34}"
              f"{r['fastest_time_s'] * 1e6:8.0f}  {dn:<18}{dt}  {str(r['best_scipy']):<14}{bs}{sr}")


STYLE = {"scipy": dict(ls="--", marker="s"), "diffrax": dict(ls="-", marker="o")}


def plot_integrators(points, problems, model, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fs = sorted({f for (m, r, f) in problems if m == model})
    fig, axes = plt.subplots(len(fs), len(REGIMES), figsize=(5.2 * len(REGIMES), 4.2 * len(fs)), squeeze=False)
    methods = list(DIFFRAX_METHODS) + [f"scipy {m}" for m in SCIPY_METHODS]
    cmap = plt.get_cmap("tab20")
    for i, f in enumerate(fs):
        for j, ratio in enumerate(REGIMES):
            ax = axes[i, j]
            for k, name in enumerate(methods):
                pts = sorted((p for p in points if p["method"] == name and p["model"] == model and
                              p["alpha_over_w"] == ratio and p["f"] == f and p["error"] is not None),
                             key=lambda p: p["rtol"], reverse=True)
                if not pts:
                    continue
                lib = "scipy" if name.startswith("scipy") else "diffrax"
                lw = 2.6 if "stzjax" in name else 1.2
                ax.loglog([p["time_s"] for p in pts], [max(p["error"], 1e-16) for p in pts], color=cmap(k),
                          lw=lw, ms=4, label=name, **STYLE[lib])
            ax.axhline(TARGET, color="k", lw=0.6, ls=":")
            regime = regime_of(ratio, f)
            ax.set_title(f"{model}, alpha/w = {ratio:g}, f = {f:.0e} ({regime})", fontsize=9)
            ax.set_xlabel("time per solve (s, median)")
            ax.set_ylabel("rel. error (max of mu/mu0, m_hat)")
            ax.grid(True, which="major", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7.5, loc="lower center", ncol=5, frameon=False)
    fig.suptitle(f"work-precision, one steady period of the stress-driven {model} S element "
                 f"(rtol 1e-3..1e-12, atol = 1e-2 rtol; solid: diffrax, dashed: scipy, thick: stzjax defaults)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_paths(points, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fs = sorted({p["f"] for p in points})
    fig, axes = plt.subplots(len(fs), len(REGIMES), figsize=(5.2 * len(REGIMES), 4.0 * len(fs)), squeeze=False)
    for i, f in enumerate(fs):
        for j, ratio in enumerate(REGIMES):
            ax = axes[i, j]
            for name, col in (("steady_state(shooting)", "C0"), ("steady_state(transient)", "C1"),
                              ("scipy LSODA transient", "C2")):
                pts = sorted((p for p in points if p["method"] == name and p["alpha_over_w"] == ratio and p["f"] == f),
                             key=lambda p: p["rtol"], reverse=True)
                if pts:
                    ax.loglog([p["time_s"] for p in pts], [max(p["error"], 1e-16) for p in pts], "o-", color=col,
                              label=f"{name} [{pts[0]['solver']}]")
            ax.axhline(TARGET, color="k", lw=0.6, ls=":")
            ax.set_title(f"nonlinear, alpha/w = {ratio:g}, f = {f:.0e}", fontsize=9)
            ax.set_xlabel("time per steady state (s)")
            ax.set_ylabel("rel. error")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle("periodic steady state: shooting vs plain transient (end to end)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ============================================================================ main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 tolerances, f = 1e-4 only, fewer repeats (~3 min)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    ap.add_argument("--replot", metavar="JSON", help="only redraw the charts and recompute the table from a saved "
                    "JSON (with the current defaults' names); the JSON's summary is updated in place")
    ap.add_argument("--prefix", default="work_precision", help="file-name prefix of the charts")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.replot:
        doc = json.loads(Path(a.replot).read_text())
        probs = {(p["model"], p["alpha_over_w"], p["f"]): None for p in doc["points"]}
        for model in ("linear", "nonlinear"):
            plot_integrators(doc["points"], probs, model, out / f"{a.prefix}_{model}.png")
        plot_paths(doc["paths"], out / f"{a.prefix}_paths.png")
        doc["summary"] = summary_table([p for p in doc["points"] if p.get("section") == "integrator"], probs)
        Path(a.replot).write_text(json.dumps(doc, indent=1))
        print_table(doc["summary"])
        return
    t_start = time.perf_counter()
    if a.quick:
        fs, rtols, reps, reps_sp = (1e-4,), (1e-4, 1e-7, 1e-10), 5, 3
        path_rtols = (1e-8,)
        grad_cases = [(3.0, 1e-4)]
        grad_variants = ("shooting, reverse (implicit function)", "shooting, forward (ForwardMode)")
    else:
        fs, rtols, reps, reps_sp = (1e-5, 1e-4), tuple(10.0 ** -k for k in range(3, 13)), 7, 5
        path_rtols = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)
        grad_cases = [(r, f) for r in REGIMES for f in fs]
        grad_variants = ("shooting, reverse (implicit function)", "shooting, forward (ForwardMode)",
                         "transient, reverse (through the solver)", "transient, forward (ForwardMode)")
    print(f"work_precision {'--quick' if a.quick else '(full)'}: {platform.processor() or platform.machine()}, "
          f"jax {jax.__version__} on {jax.devices()[0]}, diffrax {dfx.__version__}", flush=True)

    # reference per problem
    t0 = time.perf_counter()
    problems = {}
    dopri8 = make_period(dfx.Dopri8())
    for model in ("linear", "nonlinear"):
        for ratio in REGIMES:
            for f in fs:
                el = NumpyElement(ratio, f, model)
                ref = reference(el, ratio, f, model, radau=not a.quick)
                ys, _, ok = dopri8(jnp.array([ref["u0"], 0, 0, 0.0]), el.args, jnp.asarray(model == "nonlinear"),
                                   jnp.asarray(REF_RTOL), jnp.asarray(1e-15), jnp.asarray(ref["tstar"]),
                                   *(jnp.asarray(c) for c in PLAIN))
                d8_ratio = 1.0 / (1.0 + float(ys[1, 2]) / math.pi)
                d8_m = float(el.args.m_scale) * float(ys[0, 0])
                ref["crosscheck"] = dict(
                    dopri8_ratio=rel(d8_ratio, ref["ratio"]), dopri8_m_hat=rel(d8_m, ref["m_hat"]),
                    **({} if a.quick else dict(radau_ratio=rel(ref.pop("radau_ratio"), ref["ratio"]),
                                               radau_m_hat=rel(ref.pop("radau_m_hat"), ref["m_hat"]))))
                ref.pop("radau_ratio", None), ref.pop("radau_m_hat", None)
                ref["stiffness_ratio"] = float(stiffness_ratio(PARAMS, condition(ratio), f))
                ref["regime"] = regime_of(ratio, f)
                problems[(model, ratio, f)] = dict(el=el, ref=ref)
    worst = max(max(p["ref"]["crosscheck"].values()) for p in problems.values())
    t_ref = time.perf_counter() - t0
    print(f"references ({len(problems)} problems) in {t_ref:.1f} s; worst cross-check spread {worst:.1e}", flush=True)

    t0 = time.perf_counter()
    pts = integrator_study(problems, rtols, reps, reps_sp)
    t_int = time.perf_counter() - t0
    print(f"integrator study: {len(pts)} points in {t_int:.1f} s", flush=True)
    rows = summary_table(pts, problems)
    print_table(rows)

    t0 = time.perf_counter()
    ppts = paths_study(problems, path_rtols, reps, reps_sp)
    t_paths = time.perf_counter() - t0
    print(f"\nsteady state vs transient: {len(ppts)} points in {t_paths:.1f} s")
    for p in ppts:
        print(f"  a/w {p['alpha_over_w']:>6g} f {p['f']:.0e} {p['method']:<26}[{p['solver']:<8}] rtol {p['rtol']:.0e} "
              f"err {p['error']:.1e} {p['time_s'] * 1e3:9.3f} ms  n_rhs {p['n_rhs']:>8d}  {p['result']}")

    t0 = time.perf_counter()
    gpts = gradient_study(grad_cases, max(3, reps - 2), grad_variants)
    t_grad = time.perf_counter() - t0
    print(f"\ngradients (Jacobian of [mu/mu0, m_hat] w.r.t. 6 parameters), {t_grad:.1f} s:")
    for p in gpts:
        extra = (f"  max rel diff vs shooting-reverse {p['max_rel_diff_vs_shooting_reverse']:.1e}"
                 if "max_rel_diff_vs_shooting_reverse" in p else "")
        print(f"  a/w {p['alpha_over_w']:>6g} f {p['f']:.0e} {p['variant']:<44} {p['time_s'] * 1e3:9.3f} ms"
              f"  x{p['ratio_to_forward']:6.2f} of forward{extra}")

    plot_integrators(pts, problems, "linear", out / "work_precision_linear.png")
    plot_integrators(pts, problems, "nonlinear", out / "work_precision_nonlinear.png")
    plot_paths(ppts, out / "work_precision_paths.png")
    total = time.perf_counter() - t_start
    doc = dict(
        mode="quick" if a.quick else "full", total_s=total,
        section_s=dict(reference=t_ref, integrators=t_int, paths=t_paths, gradients=t_grad),
        machine=dict(processor=platform.processor(), machine=platform.machine(), python=sys.version.split()[0],
                     jax=jax.__version__, diffrax=dfx.__version__, device=str(jax.devices()[0])),
        task=("one steady period of the stress-driven S element from the shooting steady state, stepping exactly to "
              "the reference time of max m; error = max(rel. err. of modulus ratio, rel. err. of m_hat); "
              "atol = 1e-2 rtol; time = median after warm-up"),
        target_error=TARGET, p_Pa=P_REF,
        references=[dict(model=k[0], alpha_over_w=k[1], f=k[2], **v["ref"]) for k, v in problems.items()],
        points=pts, summary=rows, paths=ppts, gradients=gpts,
    )
    (out / "work_precision.json").write_text(json.dumps(doc, indent=1))
    print(f"\nwrote {out}/work_precision.json, work_precision_{{linear,nonlinear,paths}}.png; total {total:.1f} s")


if __name__ == "__main__":
    main()
