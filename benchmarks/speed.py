"""Speed of the stzjax element against scipy, like for like: one stress-driven nonlinear element solved to rel. error 1e-6.

    .venv/bin/python benchmarks/speed.py [--quick | --tiny] [--out benchmarks/results]

Task, identical for every side: the periodic steady-state observables (modulus_ratio, loss = storage tan_delta, i.e.
SteadyState.loss, and m_hat) of ONE stress-driven nonlinear element; error = max of the three relative errors
against a reference; "met" = error <= 1e-6. A point whose solve fails (result != 0, a scipy failure, or the per-call
time cap) is "not met", never a fast time.

Points: S wave, p = 0.141 MPa (reconstructed condition), default STZParams(), alpha/w in {0.05, 3, 300} x f in
{1e-6, 1e-5, 1e-4}; the shipped point with the largest element.stiffness_ratio (the shipped dataset under its own
generator's parameters and alpha(p): metadata["generator"]); the stiff regression case (P wave, p = 0.05 MPa,
v0 = 240.83 m/s, alpha = 3.3636e5 1/s, f = 1e-4, chi0 = 0.062, chi1_P = 0.015, log10_p0 = 31, as stzjax predict
builds it). --quick: alpha/w = 3, f = 1e-4 and the stiff case. --tiny (a smoke run of every section, its numbers
not the README's): alpha/w = 3, f = 1e-4 only, one timing round, 2 nonstiff shipped points in the batch (not the
stiffest), N = 64 table.

Reference: stzjax steady_state at rtol 1e-13 (atol 1e-15), cross-checked with scipy half-period shooting at rtol
1e-13 (DOP853 nonstiff, Radau stiff, regime by solve.choose_regime); the spread is recorded. If the stzjax
reference fails, the scipy one is used (recorded).

Sides (each measured: single unbatched calls, median after warm-up; compile / first call reported apart):
1. stzjax: solve.steady_state(params, cond, f) (solver and controller chosen by the library from the point's
   stiffness), "default": no options (rtol 1e-10, atol 1e-12); "tuned": config=SolverConfig(rtol=r, atol=1e-2 r),
   r the loosest of the ladder 1e-4 .. 1e-12 that meets 1e-6 (loose to tight, up to the first that meets it; each r
   compiles its own solve).
2. scipy plain transient, RK45, DOP853, Radau, BDF, LSODA (analytic Jacobian for the implicit ones, the numpy
   element of _common.py): from m = 0 (state [u, g, Qc, Qs] = 0) for solve.default_transient_periods periods, then
   one period with the projections from [u, 0, 0, 0] (dense output: m_hat from the maximum of m, refined by brentq
   on dm/dt); per method the loosest rtol of the ladder (atol = 1e-2 rtol) that meets 1e-6, going from loose to
   tight and stopping at the first rung that meets it or whose first call exceeds the time cap.
3. scipy half-period shooting, the same algorithm as stzjax: secant iteration (scipy.optimize.root_scalar) on
   r(u0) = u(1/2; u0) + u0 from the closed-form linear start (element.initial_guess, computed outside the timing),
   solve_ivp DOP853 (nonstiff) / Radau (stiff), then one half period with the projections (doubled by the
   antisymmetry) and m_hat from |u| over it; same ladder and cap.
   The compared configurations are then timed again side by side: interleaved rounds (stzjax default and tuned,
   every scipy transient method within 2x of the fastest in the search, scipy shooting), median per side.
4. Gradients: the Jacobian of the three observables w.r.t. (chi0, chi1 of the point's wave, log10_p0, eps0, alpha)
   through steady_state at the default tolerances: jax.jacrev (implicit-function theorem, reverse mode) and
   jax.jacfwd with diffrax.ForwardMode (full run only), jitted, against the jitted forward solve of the same
   function (the ratio) and the public default call; scipy: central differences (10 solves, relative step 1e-3) of
   its fastest method at its rtol, actually timed. All interleaved. --quick: nonstiff points only.
5. Batch: all shipped points (softening and compaction points of the shipped dataset, its generator's parameters
   and alpha(p)) in one public call stzjax.forward.observables(params, cond, f, model="nonlinear", element="ode"),
   against the sum of the per-point medians of single default solves of the same points, interleaved rounds
   (one batch call, then every single solve once). --quick: every 11th shipped point and the stiffest.
6. Table: element_table.steady_state on N = 1e4 (--quick 1e3) random in-domain points, forward and value + gradient
   (jax.value_and_grad of the sum of modulus_ratio, tan_delta and m_hat w.r.t. all parameters), points per second.

Targets (booleans with their numbers in "targets"): single default solve <= 1 ms at every shipped point; stzjax
tuned >= 10x faster than the best scipy transient and than scipy shooting, per point (lower bound when scipy met
nothing within the cap); gradient <= 3x forward per point (best AD variant, each variant recorded); batch <= 2x the
sum of singles; table >= 1e5 points/s with gradient.

Compilation goes through the persistent cache of stzjax.cache (as the CLI and the tests do; STZJAX_CACHE_DIR=off
for cold compiles): "first call" times are then compile-or-cache-load. Output: speed.json in --out and a table.
"""

from __future__ import annotations

import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (first: imports stzjax before diffrax, see _common)
import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq, root_scalar

import stzjax

stzjax.configure()  # float64, and equinox's NaN error mode before diffrax is imported (stzjax.runtime)
from _common import (ATOL_FACTOR, P_REF, REF_RTOL, TARGET, NumpyElement, banner, document, parse_args, rel,
                     scipy_solve, timed, write)
from stzjax import element_table, solve
from stzjax.calibration.points import CalibrationData
from stzjax.cache import enable_compilation_cache
from stzjax.data import load_dataset, reconstructed_path
from stzjax.element import element_args, initial_guess, stiffness_ratio
from stzjax.harmonics import moduli_from_projections
from stzjax.params import take_rows

LADDER = tuple(10.0 ** -k for k in range(4, 13))
DEFAULT_RTOL = 1e-10  # SolverConfig's default (atol 1e-12 = ATOL_FACTOR * rtol)
TRANSIENT_METHODS = ("RK45", "DOP853", "Radau", "BDF", "LSODA")
THETA = ("chi0", "chi1 (of the wave)", "log10_p0", "eps0", "alpha")
FD_REL_STEP = 1e-3
ROOT = Path(__file__).resolve().parents[1]


def arrays(tree):
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=float), tree)


def settings_for(mode):
    """Settings: rounds of interleaved stzjax / scipy timing, time cap per scipy call [s], shipped-point stride,
    table N, jacfwd variant, gradients at stiff points (--quick: no, their reverse-mode compile alone is ~30 s)."""
    return {"full": dict(rounds=7, rounds_scipy=5, cap_s=3.0, stride=1, n_table=10_000, jacfwd=True,
                         stiff_gradients=True, batch_stiffest=True),
            "quick": dict(rounds=5, rounds_scipy=3, cap_s=1.0, stride=11, n_table=1000, jacfwd=False,
                          stiff_gradients=False, batch_stiffest=True),
            # tiny: every section once; 2 of the 176 shipped points, without the stiffest: tracing the vmapped
            # stiff solve alone takes ~25 s, from the disk cache too
            "tiny": dict(rounds=1, rounds_scipy=1, cap_s=0.5, stride=88, n_table=64, jacfwd=False,
                         stiff_gradients=False, batch_stiffest=False)}[mode]


# ============================================================================ points
def shipped():
    """(params, per-point conditions, f) of the shipped dataset under its generator's parameters and alpha(p)."""
    ds = load_dataset(reconstructed_path())
    g = ds.metadata["generator"]
    cd = CalibrationData.from_dataset(ds)
    cond = take_rows(ds.make_conditions(np.asarray(g["alpha_per_s"], float)), cd.cond_idx)
    return stzjax.STZParams(**g["params"]), arrays(cond), np.asarray(cd.f, float)


def point(name, kind, params, cond, f):
    cond = arrays(cond)
    return dict(name=name, kind=kind, params=params, cond=cond, f=float(f),
                stiffness_ratio=float(stiffness_ratio(arrays(params), cond, jnp.asarray(f))),
                regime=solve.choose_regime(arrays(params), cond, jnp.asarray(f)))


def points_for(mode, sh):
    w = float(stzjax.reconstructed_condition("S", P_REF).omega)
    quick = mode != "full"
    grid = [(3.0, 1e-4)] if quick else [(r, f) for r in (0.05, 3.0, 300.0) for f in (1e-6, 1e-5, 1e-4)]
    pts = [point(f"S a/w={r:g} f={f:.0e}", "regime grid", stzjax.STZParams(),
                 stzjax.reconstructed_condition("S", P_REF, alpha=r * w), f) for r, f in grid]
    params, cond, fs = sh
    i = int(np.argmax(np.asarray(stiffness_ratio(arrays(params), cond, jnp.asarray(fs)))))
    c = take_rows(cond, i)
    if not quick:
        pts.append(point(f"shipped stiffest ({'P' if float(c.is_p) else 'S'} p={float(c.p) / 1e6:g} MPa "
                         f"f={fs[i]:.0e})", f"shipped stiffest (index {i})", params, c, fs[i]))
    if mode == "tiny":  # one nonstiff point: a stiff one's tolerance ladder compiles a solve per rung
        return pts
    pts.append(point("stiff case (P p=0.05 MPa)", "stiff regression case",
                     stzjax.STZParams(chi0=0.062, chi1_P=0.015, log10_p0=31.0),
                     stzjax.make_condition("P", 0.05e6, 3.3636e5, v0=240.83), 1e-4))
    return pts


# ============================================================================ numpy element, scipy sides
class Element(NumpyElement):
    """_common.NumpyElement (rhs, analytic Jacobian) at any (params, cond, f), S or P wave: the coefficients again
    from the model card in math, checked against element.element_args (check=False inside timed finite differences)."""

    class TimeUp(Exception):
        pass

    def __init__(self, params, cond, f, check=True):
        q = {k: float(getattr(params, k)) for k in ("eps0", "epsZ", "chi0", "chi1_S", "chi1_P", "log10_p0",
                                                      "s0_over_p")}
        is_p = float(cond.is_p) > 0.5
        p, mu0, w, alpha = (float(v) for v in (cond.p, cond.modulus0, cond.omega, cond.alpha))
        c_k, c_f = (math.sqrt(3), math.sqrt(3)) if is_p else (2.0, 1.0)
        chi = q["chi0"] + q["chi1_P" if is_p else "chi1_S"] * math.tanh(10 ** ((q["log10_p0"] - math.log10(p)) / 6) * f / c_f)
        s_hat = mu0 * f
        self.a = 2 * math.pi * alpha / w
        self.x_hat = q["eps0"] / (q["epsZ"] * p) * s_hat / chi
        self.K = c_k * q["eps0"] * math.exp(-1.0 / chi) / f
        self.r0 = s_hat / (q["s0_over_p"] * p)
        m_lin = self.x_hat * alpha / math.hypot(alpha, w)
        self.m_scale = m_lin / math.sqrt(1 + m_lin**2)
        self.nonlinear = True
        self.deadline = None  # per-call time cap: rhs raises TimeUp past it (only set on probing calls)
        if check:
            self.args = element_args(arrays(params), cond, jnp.asarray(f))
            for k in ("a", "x_hat", "K", "r0", "m_scale"):
                assert abs(getattr(self, k) / float(getattr(self.args, k)) - 1) < 1e-12, k

    def rhs(self, t, y):
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise Element.TimeUp
        return super().rhs(t, y)


def orbit_max(el, sol, t0, half):
    """max over one period of u (m / m_scale) from a dense solution starting at t0 that covers a full period, or
    half of one (half=True: u(t + 1/2) = -u(t)); grid argmax, then brentq on du/dt in the bracketing cell."""
    def tau_sign(t):
        tt = np.mod(t, 1.0)
        second = half & (tt >= 0.5)
        return t0 + tt - 0.5 * second, np.where(second, -1.0, 1.0)

    def U(t):
        tau, s = tau_sign(t)
        return s * sol(tau)[0]

    def dU(t):
        tau, s = tau_sign(t)
        return float(s) * el.rhs(float(tau), sol(float(tau)))[0]

    n = 128
    ts = np.arange(n) / n
    i = int(np.argmax(U(ts)))
    lo, hi = ts[i] - 1.0 / n, ts[i] + 1.0 / n
    if dU(lo) > 0 > dU(hi):
        return float(U(brentq(dU, lo, hi, xtol=1e-14)))
    return float(U(ts[i]))


def observables_of(el, qc, qs, u_max):
    ratio, _, loss, _ = moduli_from_projections(qc, qs, "stress")
    return np.array([ratio, loss, el.m_scale * u_max])


def scipy_transient(el, method, n_periods, rtol):
    """Plain transient from 0 for n_periods, then one period with the projections: (ratio, loss, m_hat), or None."""
    atol = ATOL_FACTOR * rtol
    a = scipy_solve(el, method, np.zeros(4), 0.0, float(n_periods), rtol, atol)
    if not a.success:
        return None
    b = scipy_solve(el, method, np.array([a.y[0, -1], 0.0, 0.0, 0.0]), float(n_periods), n_periods + 1.0, rtol, atol,
                    dense_output=True)
    if not b.success:
        return None
    return observables_of(el, b.y[2, -1], b.y[3, -1], orbit_max(el, b.sol, float(n_periods), False))


def scipy_shooting(el, method, u_guess, rtol):
    """Half-period shooting (secant on r(u0) = u(1/2) + u0), then one half period with the projections."""
    atol = ATOL_FACTOR * rtol

    def resid(u0):
        s = scipy_solve(el, method, np.array([u0, 0.0, 0.0, 0.0]), 0.0, 0.5, rtol, atol)
        return s.y[0, -1] + u0 if s.success else np.nan

    r = root_scalar(resid, x0=u_guess, x1=u_guess * (1 + 1e-3) + 1e-6, method="secant", xtol=rtol, maxiter=50)
    if not r.converged or not np.isfinite(r.root):
        return None
    b = scipy_solve(el, method, np.array([r.root, 0.0, 0.0, 0.0]), 0.0, 0.5, rtol, atol, dense_output=True)
    if not b.success:
        return None
    return observables_of(el, 2 * b.y[2, -1], 2 * b.y[3, -1], orbit_max(el, b.sol, 0.0, True))


# ============================================================================ stzjax sides
def stz_solve(pt, rtol=None, cond=None, f=None):
    """The public single call: at its defaults (rtol None), else with config=SolverConfig(rtol, atol = 1e-2 rtol)
    built once (the rtol=/atol= keywords rebuild it on every call: ~0.2 ms more). Each tolerance compiles."""
    opts = {} if rtol is None else dict(config=stzjax.SolverConfig(rtol=rtol, atol=ATOL_FACTOR * rtol))
    cond, f = (pt["cond"], pt["fa"]) if cond is None else (cond, f)
    return lambda: solve.steady_state(pt["P"], cond, f, **opts)


def stz_obs(ss):
    return np.array([float(ss.modulus_ratio), float(ss.loss), float(ss.m_hat)])


def err_of(obs, ref):
    return None if obs is None else max(rel(o, r) for o, r in zip(obs, ref))


def interleaved(fns, rounds, budget_s=0.05, cap_s=8.0):
    """Side-by-side timing: `rounds` passes over fns (after one warm-up call each); in a pass each fn is called k
    times, k ~ budget_s / its warm-up time (1..10), so fast sides get more samples; a fn whose samples already
    sum past cap_s is not called again (>= 2 samples). Returns ({name: median s}, {name: samples})."""
    warm = {}
    for k, fn in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        warm[k] = time.perf_counter() - t0
    inner = {k: int(min(10, max(1, budget_s / max(t, 1e-6)))) for k, t in warm.items()}
    ts = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            if len(ts[k]) >= 2 and sum(ts[k]) > cap_s:
                continue
            for _ in range(inner[k]):
                t0 = time.perf_counter()
                jax.block_until_ready(fn())
                ts[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in ts.items()}, {k: len(v) for k, v in ts.items()}


# ============================================================================ 0. references
def reference(pt):
    t0 = time.perf_counter()
    ss = jax.block_until_ready(stz_solve(pt, REF_RTOL)())
    # first call: compiles (or loads from the persistent cache) the solve at this tolerance
    stz = dict(values=stz_obs(ss).tolist(), result=int(ss.result), first_call_s=time.perf_counter() - t0)
    method = "Radau" if pt["regime"] == "stiff" else "DOP853"
    t0 = time.perf_counter()
    sp = scipy_shooting(pt["el"], method, pt["u_guess"], REF_RTOL)
    sp = dict(method=f"{method} shooting", values=None if sp is None else sp.tolist(), s=time.perf_counter() - t0)
    use = "stzjax" if stz["result"] == 0 else "scipy"
    ref = np.asarray(stz["values"] if use == "stzjax" else sp["values"])
    spread = None if sp["values"] is None or stz["result"] else err_of(sp["values"], stz["values"])
    return ref, dict(stzjax=stz, scipy=sp, used=use, spread=spread, rtol=REF_RTOL, atol=1e-15)


# ============================================================================ 1-3. single solves
def stz_rung(pt, rtol, ref):
    ss, first, t = timed(stz_solve(pt, rtol), 3)
    code, e = int(ss.result), err_of(stz_obs(ss), ref)
    return dict(rtol=DEFAULT_RTOL if rtol is None else rtol, error=e, result=code, met=code == 0 and e <= TARGET,
                search_time_s=t, first_call_s=first, n_steps=int(ss.n_steps))


def stz_ladder(pt, ref):
    """Loose to tight up to the first rung that meets the target (every rung compiles its own solve), and the
    default call."""
    rungs = []
    for r in LADDER:
        rungs.append(stz_rung(pt, r, ref))
        if rungs[-1]["met"]:
            break
    return rungs, stz_rung(pt, None, ref), next((g for g in rungs if g["met"]), None)


def scipy_ladder(call, el, cap_s):
    """Loose to tight, one probing call per rung under the time cap: the first rung that meets the target, or not
    met (time cap, failure, ladder end). The selected rung is timed later, interleaved with the other sides."""
    rungs, sel = [], None
    for r in LADDER:
        el.deadline = time.perf_counter() + cap_s
        t0 = time.perf_counter()
        try:
            obs, why = call(r), None
        except Element.TimeUp:
            obs, why = None, f"time cap {cap_s:g} s"
        probe = time.perf_counter() - t0
        el.deadline = None
        if obs is None and why is None:
            why = "solver or root failure"
        e = err_of(obs, el.ref)
        rung = dict(rtol=r, error=e, probe_s=probe, failure=why, met=e is not None and e <= TARGET)
        rungs.append(rung)
        if why and why.startswith("time cap"):
            break
        if rung["met"]:
            sel = rung
            break
    return dict(ladder=rungs, met=sel is not None, rtol=sel and sel["rtol"], probe_s=sel and sel["probe_s"],
                error=sel and sel["error"], why_not=None if sel else (rungs[-1]["failure"] or "ladder end not met"))


def single_study(pt, st):
    el = pt["el"]
    ref, refinfo = reference(pt)
    el.ref = ref
    rungs, default, tuned = stz_ladder(pt, ref)
    n_per = int(float(solve.default_transient_periods(pt["cond"])))
    trans = {m: scipy_ladder(lambda r, m=m: scipy_transient(el, m, n_per, r), el, st["cap_s"])
             for m in TRANSIENT_METHODS}
    sh_method = "Radau" if pt["regime"] == "stiff" else "DOP853"
    shoot = scipy_ladder(lambda r: scipy_shooting(el, sh_method, pt["u_guess"], r), el, st["cap_s"])
    shoot["method"] = sh_method
    # side by side: the configurations being compared, interleaved
    fns = {"stzjax default": stz_solve(pt)}
    if tuned:
        fns["stzjax tuned"] = stz_solve(pt, tuned["rtol"])
    met = {m: v for m, v in trans.items() if v["met"]}
    fastest = min((v["probe_s"] for v in met.values()), default=None)
    for m, v in met.items():
        if v["probe_s"] <= 2 * fastest:  # the probe (one call) is noisy: every method within 2x goes on
            fns[f"scipy {m} transient"] = lambda m=m, r=v["rtol"]: scipy_transient(el, m, n_per, r)
    if shoot["met"]:
        fns[f"scipy {sh_method} shooting"] = lambda r=shoot["rtol"]: scipy_shooting(el, sh_method, pt["u_guess"], r)
    med, n = interleaved(fns, st["rounds_scipy"], cap_s=4 * st["cap_s"])
    tr_best = min((k for k in med if k.endswith("transient")), key=med.get, default=None)
    sh_key = f"scipy {sh_method} shooting" if shoot["met"] else None
    t_tuned = med.get("stzjax tuned")

    def speedup(key, reasons):
        """scipy / stzjax tuned. When scipy met nothing (time cap, failure or accuracy within the ladder), the
        speed-up is unknown; cap / stzjax is then recorded as a lower bound (scipy's time cap) and judged."""
        if t_tuned is None:
            return dict(speedup=None, lower_bound=None, met=False, why="stzjax tuned not met")
        if key is None:
            lb = st["cap_s"] / t_tuned
            return dict(speedup=None, lower_bound=lb, met=lb >= 10, why="scipy not met: " + "; ".join(reasons))
        return dict(speedup=med[key] / t_tuned, lower_bound=None, met=med[key] / t_tuned >= 10,
                    speedup_of_default=med[key] / med["stzjax default"] if default["result"] == 0 else None)

    return dict(
        reference=refinfo, n_transient_periods=n_per,
        stzjax=dict(ladder=rungs, default=dict(default, time_s=med["stzjax default"]),
                    tuned=None if tuned is None else dict(tuned, time_s=t_tuned)),
        scipy_transient=dict(methods=trans, best=tr_best and dict(method=tr_best.split()[1], time_s=med[tr_best],
                                                                  rtol=trans[tr_best.split()[1]]["rtol"])),
        scipy_shooting=dict(shoot, time_s_interleaved=sh_key and med[sh_key]),
        interleaved=dict(median_s=med, samples=n),
        vs_transient=speedup(tr_best, [f"{m}: {v['why_not']}" for m, v in trans.items()]),
        vs_shooting=speedup(sh_key, [f"{sh_method}: {shoot['why_not']}"]),
        default_over_tuned=med["stzjax default"] / t_tuned if t_tuned else None)


# ============================================================================ 4. gradients
def with_theta(params, cond, theta):
    """params and cond with theta = (chi0, chi1, log10_p0, eps0, alpha); chi1 goes into both chi1_S and chi1_P (only
    the point's wave reads it) so that S and P points share one compile per regime."""
    params = eqx.tree_at(lambda q: (q.chi0, q.chi1_S, q.chi1_P, q.log10_p0, q.eps0), params,
                         (theta[0], theta[1], theta[1], theta[2], theta[3]))
    return params, eqx.tree_at(lambda c: c.alpha, cond, theta[4])


def theta0(pt):
    p, c = pt["params"], pt["cond"]
    chi1 = p.chi1_P if float(c.is_p) > 0.5 else p.chi1_S
    return np.array([p.chi0, chi1, p.log10_p0, p.eps0, float(c.alpha)], float)


def obs_theta(theta, params, cond, f, config):
    params, cond = with_theta(params, cond, theta)
    ss = solve.steady_state(params, cond, f, config=config)
    return jnp.stack([ss.modulus_ratio, ss.loss, ss.m_hat, ss.result.astype(float)])


FWD = eqx.filter_jit(obs_theta)
REV = eqx.filter_jit(jax.jacrev(lambda *a: obs_theta(*a)[:3]))
FWD_MODE = eqx.filter_jit(jax.jacfwd(lambda th, p, c, f, cfg: obs_theta(th, p, c, f, cfg.replace(adjoint=dfx.ForwardMode()))[:3]))


def gradient_study(pt, single, st):
    th = jnp.asarray(theta0(pt))
    cfg = solve.choose_config(pt["P"], pt["cond"], pt["fa"])  # the default call's solver, decided outside jit
    a = (th, pt["P"], pt["cond"], pt["fa"], cfg)
    variants = {"jacrev": REV, **({"jacfwd (ForwardMode)": FWD_MODE} if st["jacfwd"] else {})}
    first, outs = {}, {}
    for k, fn in {"forward (jit)": FWD, **variants}.items():
        t0 = time.perf_counter()
        outs[k] = np.asarray(jax.block_until_ready(fn(*a)))
        first[k] = time.perf_counter() - t0
    code, jac = int(outs["forward (jit)"][3]), outs["jacrev"]
    fns = {"forward (jit)": lambda: FWD(*a), "stzjax default (public call)": stz_solve(pt),
           **{k: (lambda fn=fn: fn(*a)) for k, fn in variants.items()}}
    # scipy: central differences of its fastest method (transient or shooting) at that method's rtol
    tb, ts = single["scipy_transient"]["best"], single["scipy_shooting"]["time_s_interleaved"]
    fd_out, steps = [], FD_REL_STEP * np.abs(theta0(pt))
    if tb or ts:
        if tb and (ts is None or tb["time_s"] <= ts):
            m, r, kind = tb["method"], tb["rtol"], "transient"
            solve1 = lambda el: scipy_transient(el, m, single["n_transient_periods"], r)  # noqa: E731
        else:
            m, r, kind = single["scipy_shooting"]["method"], single["scipy_shooting"]["rtol"], "shooting"
            solve1 = lambda el: scipy_shooting(el, m, pt["u_guess"], r)  # noqa: E731
        t0v, cond_f = theta0(pt), jax.tree.map(float, pt["cond"])

        def fd():
            cols = []
            for i, h in enumerate(steps):
                hi, lo = (solve1(Element(*with_theta(pt["params"], cond_f, t0v + s * h * np.eye(len(t0v))[i]),
                                         pt["f"], check=False)) for s in (1, -1))
                cols.append(np.full(3, np.nan) if hi is None or lo is None else (hi - lo) / (2 * h))
            fd_out[:] = [np.stack(cols, axis=1)]
            return fd_out[0]

        fns[f"scipy central differences ({m} {kind}, rtol {r:g})"] = fd
    med, n = interleaved(fns, st["rounds_scipy"], cap_s=4 * st["cap_s"])
    out = dict(theta=list(THETA), theta0=theta0(pt).tolist(), forward_result=code, first_call_s=first, median_s=med,
               samples=n, jacobian_jacrev=jac.tolist(),
               ratio_to_forward={k: med[k] / med["forward (jit)"] for k in variants},
               ratio_to_public_default={k: med[k] / med["stzjax default (public call)"] for k in variants},
               # what the public call adds to the same compiled solve (choose_config's eager stiffness check, dispatch)
               public_call_overhead_s=med["stzjax default (public call)"] - med["forward (jit)"])
    if "jacfwd (ForwardMode)" in outs:
        out["jacfwd_vs_jacrev_max_rel_diff"] = float(np.max(np.abs(outs["jacfwd (ForwardMode)"] - jac)
                                                            / np.maximum(np.abs(jac), 1e-300)))
    if fd_out:
        key = next(k for k in med if k.startswith("scipy"))
        # entries that differences of 1e-6-accurate solves can resolve: the step moves the observable by > 1e-4
        big = np.abs(jac * steps) > 100 * TARGET * np.abs(pt["el"].ref)[:, None]
        out.update(scipy_fd=key, scipy_fd_over_jacrev=med[key] / med["jacrev"], scipy_fd_jacobian=fd_out[0].tolist(),
                   fd_vs_jacrev_max_rel_diff_resolvable=float(np.max(np.abs(fd_out[0] - jac)[big] / np.abs(jac)[big])),
                   fd_resolvable_entries=int(big.sum()))
    best = min(variants, key=lambda k: med[k])
    out.update(best_variant=best, best_ratio=out["ratio_to_forward"][best],
               met=out["ratio_to_forward"][best] <= 3 and code == 0)
    return out


# ============================================================================ 5. batch, 6. table
def batch_study(sh, st):
    params, cond, fs = sh
    ratios = np.asarray(stiffness_ratio(arrays(params), cond, jnp.asarray(fs)))
    idx = np.arange(0, len(fs), st["stride"])
    if st["batch_stiffest"]:
        idx = np.union1d(idx, [int(np.argmax(ratios))])
    P, c, f = arrays(params), take_rows(cond, idx), jnp.asarray(fs[idx])
    singles = [stz_solve(dict(P=P), None, take_rows(c, i), f[i]) for i in range(len(idx))]
    batch = lambda: stzjax.forward.observables(P, c, f, model="nonlinear", element="ode")  # noqa: E731
    t0 = time.perf_counter()
    obs = jax.block_until_ready(batch())
    first_batch = time.perf_counter() - t0
    one = [jax.block_until_ready(s()) for s in singles]  # warm-up (compile) of the singles
    codes = [int(o.result) for o in one]
    # the batch must give the singles' numbers (a fast wrong batch would not be like for like)
    agree = max(max(rel(obs.modulus_ratio[k], o.modulus_ratio), rel(obs.m_hat[k], o.m_hat)) for k, o in enumerate(one))
    tb, ts = [], [[] for _ in singles]
    for _ in range(st["rounds"]):
        t0 = time.perf_counter()
        jax.block_until_ready(batch())
        tb.append(time.perf_counter() - t0)
        for k, s in enumerate(singles):
            t0 = time.perf_counter()
            jax.block_until_ready(s())
            ts[k].append(time.perf_counter() - t0)
    med = np.array([statistics.median(t) for t in ts])
    t_batch = statistics.median(tb)
    j = int(np.argmax(med))
    name = lambda k: (f"{'P' if float(c.is_p[k]) else 'S'} p={float(c.p[k]) / 1e6:g} MPa "  # noqa: E731
                      f"f={float(f[k]):.3g} (index {int(idx[k])}, stiffness {ratios[idx[k]]:.3g})")
    bres = np.asarray(obs.result)
    return dict(
        params_source="dataset metadata['generator'] (params, alpha_per_s)", n_points=len(idx),
        indices=idx.tolist(), rounds=st["rounds"],
        single=dict(median_s=med.tolist(), results=codes, max_s=float(med[j]), max_point=name(j),
                    median_of_medians_s=float(np.median(med)), n_failed=int(np.sum(np.array(codes) != 0)),
                    n_over_1ms=int(np.sum(med > 1e-3))),
        batch=dict(call="stzjax.forward.observables(params, cond, f, model='nonlinear', element='ode')",
                   median_s=t_batch, first_call_s=first_batch, n_failed=int(np.sum(bres != 0)),
                   max_rel_diff_vs_singles=agree,
                   failed=[name(k) + f": code {int(bres[k])}" for k in np.nonzero(bres)[0]]),
        sum_of_single_medians_s=float(med.sum()), batch_over_sum=t_batch / float(med.sum()))


def table_points(n, seed=0):
    """n random conditions and drives inside the table's domain (wave S/P, p 0.05..2.5 MPa, reconstructed v0,
    alpha/w 1e-2..1e4, f 1e-6..1e-4; points outside the domain are redrawn)."""
    rng = np.random.default_rng(seed)
    conds, fs, have = [], [], 0
    while have < n:
        m = 2 * n
        wave = rng.integers(0, 2, m)
        p = 10 ** rng.uniform(np.log10(0.05e6), np.log10(2.5e6), m)
        v0 = np.asarray(stzjax.reconstructed_v0("S", p)) * np.where(wave == 1, stzjax.params.RECON_VP_OVER_VS, 1.0)
        w = np.asarray(stzjax.params.fundamental_omega(v0))
        c = stzjax.Condition(is_p=jnp.asarray(wave, float), p=jnp.asarray(p), modulus0=jnp.asarray(2400.0 * v0**2),
                             omega=jnp.asarray(w), alpha=jnp.asarray(w * 10 ** rng.uniform(-2, 4, m)),
                             rho=jnp.full(m, 2400.0), L=jnp.full(m, stzjax.params.DEFAULT_L))
        f = jnp.asarray(10 ** rng.uniform(-6, -4, m))
        ok = np.nonzero(np.asarray(element_table.steady_state(PARAMS_T, c, f).result) == 0)[0]
        conds.append(take_rows(c, ok)), fs.append(f[ok])
        have += ok.size
    c = jax.tree.map(lambda *x: jnp.concatenate(x)[:n], *conds)
    return c, jnp.concatenate(fs)[:n]


PARAMS_T = arrays(stzjax.STZParams())


def table_study(st):
    n = st["n_table"]
    c, f = table_points(n)
    fwd = jax.jit(lambda p, c, f: element_table.steady_state(p, c, f))

    def loss(p, c, f):
        s = element_table.steady_state(p, c, f)
        return jnp.sum(s.modulus_ratio + s.tan_delta + s.m_hat)
    vg = jax.jit(jax.value_and_grad(loss))
    med, k = interleaved({"forward": lambda: fwd(PARAMS_T, c, f), "value_and_grad": lambda: vg(PARAMS_T, c, f)},
                         st["rounds"], budget_s=0.2)
    res = np.asarray(fwd(PARAMS_T, c, f).result)
    return dict(n_points=n, n_outside=int(np.sum(res != 0)), median_s=med, samples=k,
                points_per_s={kk: n / v for kk, v in med.items()},
                gradient="jax.value_and_grad of sum(modulus_ratio + tan_delta + m_hat) w.r.t. all STZParams leaves")


# ============================================================================ main
def dirty_files():
    """Tracked files that differ from the commit (machine()["commit"] says only "+dirty"): others edit the library."""
    out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                         text=True).stdout
    return [ln[3:] for ln in out.splitlines() if ln]


def targets(pts, batch, table):
    def per(key):
        rows = {p["name"]: p["single"][key] for p in pts}
        return dict(met=all(r["met"] for r in rows.values()), per_point=rows)
    s = batch["single"]
    return dict(
        single_le_1ms=dict(met=s["max_s"] <= 1e-3 and s["n_failed"] == 0, max_ms=1e3 * s["max_s"],
                           median_ms=1e3 * s["median_of_medians_s"], max_point=s["max_point"], n_over=s["n_over_1ms"],
                           n_points=batch["n_points"], n_failed=s["n_failed"]),
        speedup_ge_10x_vs_scipy_transient=per("vs_transient"), speedup_ge_10x_vs_scipy_shooting=per("vs_shooting"),
        gradient_le_3x_forward=dict(met=all(p["gradient"]["met"] for p in pts if p["gradient"]), per_point={
            p["name"]: dict(ratio=p["gradient"]["best_ratio"], variant=p["gradient"]["best_variant"],
                            met=p["gradient"]["met"]) for p in pts if p["gradient"]}),
        batch_le_2x_sum_of_singles=dict(met=batch["batch_over_sum"] <= 2 and batch["batch"]["n_failed"] == 0,
                                        ratio=batch["batch_over_sum"], n_failed=batch["batch"]["n_failed"]),
        table_ge_1e5_points_per_s_with_gradient=dict(met=table["points_per_s"]["value_and_grad"] >= 1e5,
                                                     points_per_s=table["points_per_s"]["value_and_grad"]))


def print_summary(pts, batch, table, tg):
    ms = lambda t: "       -" if t is None else f"{t * 1e3:8.2f}"  # noqa: E731
    print(f"\nrel. error target {TARGET:g} (max over modulus_ratio, loss, m_hat); times: ms, interleaved medians")
    print(f"{'point':<40}{'regime':>9}{'stiff':>9}{'default':>9}{'err':>8}{'tuned':>9}{'rtol':>7}"
          f"{'scipy transient':>24}{'x':>7}{'shoot':>9}{'rtol':>7}{'x':>7}{'grad/fwd':>10}")
    for p in pts:
        s = p["single"]
        d, tu, tb, sh = s["stzjax"]["default"], s["stzjax"]["tuned"], s["scipy_transient"]["best"], s["scipy_shooting"]
        xs = lambda v: f"{v['speedup']:.0f}" if v["speedup"] else (f">{v['lower_bound']:.0f}" if v["lower_bound"] else "-")  # noqa: E731
        tr = f"{tb['method']} {tb['rtol']:.0e} {tb['time_s'] * 1e3:.1f}" if tb else "not met"
        err = f"{d['error']:.0e}" if d["result"] == 0 else f"code{d['result']}"
        print(f"{p['name']:<40}{p['regime']:>9}{p['stiffness_ratio']:>9.3g}{ms(d['time_s'])}{err:>8}"
              f"{ms(tu and tu['time_s'])} {tu['rtol'] if tu else float('nan'):6.0e}{tr:>24}{xs(s['vs_transient']):>7}"
              f"{ms(sh['time_s_interleaved'])} {sh['rtol'] or float('nan'):6.0e}{xs(s['vs_shooting']):>7}"
              f"{p['gradient']['best_ratio'] if p['gradient'] else float('nan'):>10.2f}")
    b = batch
    print(f"\nshipped points ({b['n_points']}): single default solve max {b['single']['max_s'] * 1e3:.2f} ms "
          f"({b['single']['max_point']}), median {b['single']['median_of_medians_s'] * 1e3:.2f} ms, "
          f"{b['single']['n_over_1ms']} over 1 ms, {b['single']['n_failed']} failed")
    print(f"batch {b['batch']['median_s'] * 1e3:.1f} ms vs sum of singles {b['sum_of_single_medians_s'] * 1e3:.1f} ms: "
          f"ratio {b['batch_over_sum']:.2f} ({b['batch']['n_failed']} failed in the batch)")
    print(f"table ({table['n_points']} points): forward {table['points_per_s']['forward']:.3g} pts/s, "
          f"value+grad {table['points_per_s']['value_and_grad']:.3g} pts/s")
    print("targets: " + ", ".join(f"{k} {'MET' if v['met'] else 'not met'}" for k, v in tg.items()))


def run(mode, out):
    t_start = time.perf_counter()
    st = settings_for(mode)
    cache = enable_compilation_cache()
    sec = {}
    sh = shipped()
    pts = points_for(mode, sh)
    for pt in pts:
        # dtype=float: a weakly typed f would not share the compiled solve with the shipped points' f[i]
        pt["P"], pt["fa"] = arrays(pt["params"]), jnp.asarray(pt["f"], dtype=float)
        pt["el"] = Element(pt["params"], pt["cond"], pt["f"])
        pt["u_guess"] = float(initial_guess(pt["P"], pt["cond"], pt["fa"], "nonlinear", "stress", pt["el"].args)[0])
    t0 = time.perf_counter()
    for pt in pts:
        t1 = time.perf_counter()
        pt["single"] = single_study(pt, st)
        print(f"  {pt['name']:<40} single solves {time.perf_counter() - t1:6.1f} s", flush=True)
    sec["single"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for pt in pts:
        if pt["regime"] == "stiff" and not st["stiff_gradients"]:
            pt["gradient"] = None
            continue
        t1 = time.perf_counter()
        pt["gradient"] = gradient_study(pt, pt["single"], st)
        print(f"  {pt['name']:<40} gradients {time.perf_counter() - t1:6.1f} s", flush=True)
    sec["gradients"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    batch = batch_study(sh, st)
    sec["batch"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    table = table_study(st)
    sec["table"] = time.perf_counter() - t0
    tg = targets(pts, batch, table)
    rows = [dict(name=p["name"], kind=p["kind"], wave="P" if float(p["cond"].is_p) else "S", p_Pa=float(p["cond"].p),
                 alpha_per_s=float(p["cond"].alpha), alpha_over_w=float(p["cond"].alpha / p["cond"].omega), f=p["f"],
                 params={k: float(getattr(p["params"], k)) for k in ("eps0", "epsZ", "chi0", "chi1_S", "chi1_P",
                                                                      "log10_p0", "epsM", "s0_over_p")},
                 stiffness_ratio=p["stiffness_ratio"], regime=p["regime"], **p["single"], gradient=p["gradient"])
            for p in pts]
    print_summary(pts, batch, table, tg)
    doc = document(mode, time.perf_counter() - t_start, sec, dirty_files=dirty_files(),
                   compile_cache=None if cache is None else str(cache), task=__doc__.split("\n\n")[2],
                   target_error=TARGET, rtol_ladder=list(LADDER), atol_factor=ATOL_FACTOR, settings=st,
                   targets=tg, points=rows, shipped=batch, table=table)
    write(out, "speed.json", doc)


def main(argv=None):
    a = parse_args(__doc__, argv, "alpha/w = 3, f = 1e-4 and the stiff case, every 11th shipped point, N = 1e3 table",
                   tiny_help="alpha/w = 3, f = 1e-4 only, one round, 2 shipped points, N = 64 table (a smoke run)")
    banner("speed", a.mode)
    run(a.mode, Path(a.out))


if __name__ == "__main__":
    main()
