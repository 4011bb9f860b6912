"""Shared pieces of the work-precision studies (integrators.py, steady_vs_transient.py, gradients.py; the
driver work_precision.py runs all three): the problems, the numpy/scipy element, the reference solutions, the
diffrax one-period runner, the timing helper, the command line and the output documents.

Problem: the stress-driven S-wave element (linear and nonlinear, p = 0.141 MPa, reconstruction's v0),
alpha/w = 0.05, 3 and 300 (stiff: alpha cosh(x_hat) / w = 300 .. 1100), f = 1e-5 and 1e-4 (--quick: 1e-4;
--tiny: alpha/w = 3 and f = 1e-4 only, one repeat: a smoke run of every code path, its numbers not the README's).

Reference per problem: the periodic steady initial state y0 = [u*, 0, 0, 0] (u = m / m_scale) by half-period
shooting with scipy DOP853 at rtol 1e-13, the reference time t* of the maximum of m, and the observables
modulus ratio = 1 / (1 + Qc(1) / pi) and m_hat = m(t*) over one period from y0; cross-checked against diffrax
Dopri8 at rtol 1e-13 (and, in a full run, scipy Radau 1e-13) from the same y0; the spread is in the JSON.
The numpy element is the nondimensional element of element.py (time in periods, state [u, g, Qc, Qs]) written
again from the model card, with the analytic Jacobian for scipy's implicit methods.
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

# stzjax.configure() before diffrax/equinox: its EQX_ON_ERROR=nan (read once, at equinox's import) keeps host
# callbacks out of the solves, whose compiled code can then be cached on disk, as under `stzjax bench`
import stzjax

stzjax.configure()
import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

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

RESULTS = Path(__file__).resolve().parent / "results"


def condition(ratio):
    w = float(stzjax.reconstructed_condition("S", P_REF).omega)
    c = stzjax.reconstructed_condition("S", P_REF, alpha=ratio * w)
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=float), c)


def regime_of(ratio, f):
    choose = getattr(solve, "choose_regime", None)
    if choose is not None:
        return choose(PARAMS, condition(ratio), f)
    return "nonstiff"


MODES = ("full", "quick", "tiny")


def mode_settings(mode):
    """(drive amplitudes, alpha/w regimes, repeats of a diffrax call, repeats of a scipy call), shared by the three
    studies. mode: "full", "quick" or "tiny" (one nonstiff regime: the tiny run checks code paths, not numbers)."""
    return {"full": ((1e-5, 1e-4), REGIMES, 7, 5), "quick": ((1e-4,), REGIMES, 5, 3),
            "tiny": ((1e-4,), (3.0,), 1, 1)}[mode]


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


# ============================================================================ problems and references
def build_problems(mode, models=("linear", "nonlinear")):
    """{(model, alpha/w, f): {"el": NumpyElement, "ref": reference dict}} and the seconds it took (the drive
    amplitudes and regimes of mode_settings(mode); the Radau cross-check in a full run only)."""
    t0 = time.perf_counter()
    fs, regimes = mode_settings(mode)[:2]
    quick = mode != "full"
    problems = {}
    dopri8 = make_period(dfx.Dopri8())
    for model in models:
        for ratio in regimes:
            for f in fs:
                el = NumpyElement(ratio, f, model)
                ref = reference(el, ratio, f, model, radau=not quick)
                ys, _, ok = dopri8(jnp.array([ref["u0"], 0, 0, 0.0]), el.args, jnp.asarray(model == "nonlinear"),
                                   jnp.asarray(REF_RTOL), jnp.asarray(1e-15), jnp.asarray(ref["tstar"]),
                                   *(jnp.asarray(c) for c in PLAIN))
                d8_ratio = 1.0 / (1.0 + float(ys[1, 2]) / math.pi)
                d8_m = float(el.args.m_scale) * float(ys[0, 0])
                ref["crosscheck"] = dict(
                    dopri8_ratio=rel(d8_ratio, ref["ratio"]), dopri8_m_hat=rel(d8_m, ref["m_hat"]),
                    **({} if quick else dict(radau_ratio=rel(ref.pop("radau_ratio"), ref["ratio"]),
                                             radau_m_hat=rel(ref.pop("radau_m_hat"), ref["m_hat"]))))
                ref.pop("radau_ratio", None), ref.pop("radau_m_hat", None)
                ref["stiffness_ratio"] = float(stiffness_ratio(PARAMS, condition(ratio), f))
                ref["regime"] = regime_of(ratio, f)
                problems[(model, ratio, f)] = dict(el=el, ref=ref)
    worst = max(max(p["ref"]["crosscheck"].values()) for p in problems.values())
    t_ref = time.perf_counter() - t0
    print(f"references ({len(problems)} problems) in {t_ref:.1f} s; worst cross-check spread {worst:.1e}", flush=True)
    return problems, t_ref


def references(problems):
    return [dict(model=k[0], alpha_over_w=k[1], f=k[2], **v["ref"]) for k, v in problems.items()]


# ============================================================================ command line, outputs, charts
TINY_HELP = "the smallest run of every code path (CI smoke test; seconds, its numbers are not the README's)"


def add_mode_args(ap, quick_help, tiny_help=TINY_HELP):
    """--quick / --tiny (exclusive) and --out; out_dir(a) then gives the folder."""
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help=quick_help)
    g.add_argument("--tiny", action="store_true", help=tiny_help)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results; --tiny: a new "
                    "temporary folder)")


def out_dir(a, name="bench"):
    """The results folder: --out, else benchmarks/results, except for --tiny, whose numbers must never land
    among the committed results: a new temporary folder (printed). Created."""
    if a.out is None:
        if a.tiny:
            import tempfile

            a.out = tempfile.mkdtemp(prefix=f"stzjax-{name}-tiny-")
            print(f"--tiny without --out: writing to {a.out}", flush=True)
        else:
            a.out = str(RESULTS)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    return Path(a.out)


def mode_of(a):
    return "tiny" if a.tiny else "quick" if a.quick else "full"


def tiny_cache(mode):
    """A tiny run's time is its compiles: they go through the persistent cache (stzjax.cache), as under `stzjax
    bench`, which enables it for every study; a full or quick run on its own keeps its cold compile times."""
    if mode == "tiny":
        from stzjax.cache import enable_compilation_cache

        enable_compilation_cache()


def parse_args(doc, argv, quick_help, replot=False, tiny_help=TINY_HELP):
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    add_mode_args(ap, quick_help, tiny_help)
    if replot:
        ap.add_argument("--replot", metavar="JSON", help="only redraw the charts (and recompute the table) from a "
                        "saved JSON (with the current defaults' names); the JSON's summary is updated in place")
        ap.add_argument("--prefix", default="work_precision", help="file-name prefix of the charts")
    a = ap.parse_args(argv)
    a.mode = mode_of(a)
    out_dir(a)
    return a


def banner(name, mode):
    print(f"{name} {'(full)' if mode == 'full' else '--' + mode}: {platform.processor() or platform.machine()}, "
          f"jax {jax.__version__} on {jax.devices()[0]}, diffrax {dfx.__version__}", flush=True)


def commit() -> str:
    """The checkout's commit, with "+dirty" when tracked source files differ from it ("unknown" outside git)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    # the results and the pages' rendered tables are what a bench run itself rewrites: not a source change
    changed = [ln[3:] for ln in dirty.stdout.splitlines() if ln.strip()]
    pages = {"README.md", "docs/cli.md", "docs/calibration.md", "docs/models.md", "docs/performance.md"}  # render.PAGES
    source = [f for f in changed if not (f.startswith("benchmarks/results/") or f in pages)]
    return head.stdout.strip() + ("+dirty" if source else "")


def machine():
    """Where and with what a result was measured: CPU, cores, Python and package versions, the commit."""
    import os
    from importlib.metadata import PackageNotFoundError, version

    def ver(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    return dict(processor=platform.processor(), machine=platform.machine(), cpu_count=os.cpu_count(),
                python=sys.version.split()[0], jax=jax.__version__, diffrax=dfx.__version__,
                device=str(jax.devices()[0]), **{k: ver(k) for k in ("stzjax", "numpyro", "scipy", "numpy", "optax")},
                commit=commit())


def document(mode, total_s, section_s, **fields):
    """A results file: mode ("full", "quick" or "tiny"), total_s, section_s, machine, then the study's fields."""
    assert mode in MODES, mode
    return dict(mode=mode, total_s=total_s, section_s=section_s, machine=machine(), **fields)


def write(out, name, doc, charts=""):
    path = Path(out) / name
    path.write_text(json.dumps(doc, indent=1))
    print(f"wrote {path}{charts}", flush=True)
    return doc


def main(doc, argv, name, quick_help, run, replot=None, tiny_help=TINY_HELP):
    """A study's command line: run(mode, out), or with --replot JSON replot(saved, out, prefix), after which
    the JSON is written back (replot may update it)."""
    a = parse_args(doc, argv, quick_help, replot=replot is not None, tiny_help=tiny_help)
    if replot is not None and a.replot:
        saved = json.loads(Path(a.replot).read_text())
        replot(saved, Path(a.out), a.prefix)
        Path(a.replot).write_text(json.dumps(saved, indent=1))
        return
    tiny_cache(a.mode)
    banner(name, a.mode)
    run(a.mode, Path(a.out))


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ============================================================================ calibration studies
#: NUTS and MAP settings of the calibration studies (identifiability.py, sweep_workflow.py) per mode: full is the
#: shipped default sampler; tiny a smoke run of every code path.
CALIBRATION_SETTINGS = {
    "full": dict(num_warmup=1000, num_samples=1000, num_chains=4, n_restarts=16),
    "quick": dict(num_warmup=300, num_samples=300, num_chains=2, n_restarts=16),
    "tiny": dict(num_warmup=20, num_samples=20, num_chains=1, n_restarts=2, n_curve_draws=20),
}


def calibration_study_parser(doc: str) -> argparse.ArgumentParser:
    """The command line of a calibration study: --quick | --tiny and --out."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="NUTS 2 x (300 + 300)")
    g.add_argument("--tiny", action="store_true", help="NUTS 1 x (20 + 20), 2 MAP restarts (a smoke run)")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results; --tiny: a new temporary "
                    "folder, so that a smoke run's numbers never land among the committed results)")
    return ap


def calibration_study_mode(a) -> tuple[str, Path]:
    """(mode, results folder) of parsed calibration_study_parser arguments."""
    import tempfile

    mode = "tiny" if a.tiny else "quick" if a.quick else "full"
    out = Path(a.out) if a.out else (Path(tempfile.mkdtemp(prefix="stzjax-bench-tiny-")) if a.tiny else RESULTS)
    return mode, out
