"""Work-precision of the integrators ("one steady period"): diffrax solvers vs scipy peers on the driven STZ element.

    .venv/bin/python benchmarks/integrators.py [--quick | --tiny] [--out benchmarks/results]
    .venv/bin/python benchmarks/integrators.py --replot benchmarks/results/integrators.json

Problem and reference: see _common.py. Task, identical for every method: from the periodic steady initial
state y0 = [u*, 0, 0, 0], integrate the nondimensional element (time in periods, state [u, g, Qc, Qs],
element.py) over one period, stopping exactly at the reference time t* of the maximum of m (diffrax:
ClipStepSizeController step_ts; scipy: two solve_ivp calls [0, t*], [t*, 1]). Observables: modulus ratio
= 1 / (1 + Qc(1) / pi) and m_hat = m(t*). Tolerances rtol in 1e-3 .. 1e-12 (--quick: 1e-4, 1e-7, 1e-10; --tiny:
1e-5 and 1e-9 at alpha/w = 3, the regime's default Dopri8 and KenCarp4, whose IMEX split is the runner's
other branch), atol = 1e-2 rtol (the package's default ratio), the same for every method. diffrax: rtol/atol are
traced (one compile per solver, reported separately); scipy: the same equations in numpy with the analytic
Jacobian for the implicit methods. Error = max(rel. error of the modulus ratio, rel. error of m_hat). Time = median of
repeated calls after a warm-up, block_until_ready. RHS evaluations: scipy nfev (+ njev); diffrax nominal
steps x stages (solve.rhs_per_step; an implicit solver's Newton iterations are not counted).

Outputs in --out: integrators.json (references, every point, the summary), work_precision_linear.png and
work_precision_nonlinear.png (log error vs log time, one panel per regime), and a printed table: per regime,
the fastest method reaching a relative error 1e-6 and the ratio of the stzjax default to the best scipy method
there. --replot redraws the charts from a saved JSON (this file's or the combined work_precision.json) and
updates its summary in place.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (first: imports stzjax before diffrax, see _common)
import diffrax as dfx
import jax
import jax.numpy as jnp
import optimistix as optx

from _common import (ATOL_FACTOR, P_REF, PLAIN, REGIMES, TARGET, build_problems, document, make_period,
                     mode_settings, pyplot, references, regime_of, rel, scipy_period, timed, write)
from _common import main as cli
from stzjax import solve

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

TASK = ("one steady period of the stress-driven S element from the shooting steady state, stepping exactly to "
        "the reference time of max m; error = max(rel. err. of modulus ratio, rel. err. of m_hat); "
        "atol = 1e-2 rtol; time = median after warm-up")


def rtols_for(mode):
    # tiny: a loose tolerance where some methods miss the target (both sides of fastest_at), a tight one where all
    # meet it (the summary's every column, which render.py needs)
    return {"full": tuple(10.0 ** -k for k in range(3, 13)), "quick": (1e-4, 1e-7, 1e-10), "tiny": (1e-5, 1e-9)}[mode]


def methods_for(mode):
    """The diffrax methods of a run: all, or (--tiny) the regime's default and KenCarp4, the runner's IMEX branch
    (each method is its own trace: an implicit one takes seconds even from the disk cache)."""
    if mode != "tiny":
        return DIFFRAX_METHODS
    return {k: v for k, v in DIFFRAX_METHODS.items() if k.startswith(("Dopri8 [stzjax", "KenCarp4"))}


# ============================================================================ 1. integrators
def integrator_study(problems, rtols, reps, reps_scipy, methods=DIFFRAX_METHODS):
    points = []
    for name, (solver, ctrl) in methods.items():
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


# ============================================================================ summary, charts
def default_method_name(regime):
    return "Kvaerno5 [stzjax stiff default: Chord, PI, dtmax 1/64]" if regime == "stiff" else "Dopri8 [stzjax nonstiff default]"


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
    plt = pyplot()
    fs = sorted({f for (m, r, f) in problems if m == model})
    regimes = [r for r in REGIMES if any(k[1] == r for k in problems)]  # a tiny run has one
    fig, axes = plt.subplots(len(fs), len(regimes), figsize=(5.2 * len(regimes), 4.2 * len(fs)), squeeze=False)
    methods = list(DIFFRAX_METHODS) + [f"scipy {m}" for m in SCIPY_METHODS]
    cmap = plt.get_cmap("tab20")
    for i, f in enumerate(fs):
        for j, ratio in enumerate(regimes):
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


def plot_all(points, problems, out, prefix="work_precision"):
    for model in ("linear", "nonlinear"):
        plot_integrators(points, problems, model, Path(out) / f"{prefix}_{model}.png")


def replot(doc, out, prefix):
    """Redraw the charts from a saved document and recompute its summary (in place)."""
    probs = {(p["model"], p["alpha_over_w"], p["f"]): None for p in doc["points"]}
    plot_all(doc["points"], probs, out, prefix)
    doc["summary"] = summary_table([p for p in doc["points"] if p.get("section") == "integrator"], probs)
    print_table(doc["summary"])


# ============================================================================ main
def run(mode, out, problems=None, t_ref=None):
    """The study ("full", "quick" or "tiny"); writes integrators.json and the two charts into out and returns the
    document. problems and t_ref: references already computed (by the driver), else computed here."""
    t_start = time.perf_counter() - (0.0 if problems is None else t_ref)  # total_s counts the references
    _, _, reps, reps_sp = mode_settings(mode)
    if problems is None:
        problems, t_ref = build_problems(mode)
    t0 = time.perf_counter()
    pts = integrator_study(problems, rtols_for(mode), reps, reps_sp, methods_for(mode))
    t_int = time.perf_counter() - t0
    print(f"integrator study: {len(pts)} points in {t_int:.1f} s", flush=True)
    rows = summary_table(pts, problems)
    print_table(rows)
    plot_all(pts, problems, out)
    doc = document(mode, time.perf_counter() - t_start, dict(reference=t_ref, integrators=t_int),
                   task=TASK, target_error=TARGET, p_Pa=P_REF, references=references(problems), points=pts,
                   summary=rows)
    return write(out, "integrators.json", doc, ", work_precision_{linear,nonlinear}.png")


def main(argv=None):
    cli(__doc__, argv, "integrators", "3 tolerances, f = 1e-4 only, fewer repeats (~1.5 min)", run, replot,
        "alpha/w = 3, f = 1e-4, 2 tolerances, 2 diffrax methods, 1 repeat (a smoke run: seconds)")


if __name__ == "__main__":
    main()
