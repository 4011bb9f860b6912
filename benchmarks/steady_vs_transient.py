"""Periodic steady state vs plain transient, end to end: stzjax.steady_state(method="shooting" | "transient")
against scipy LSODA on the plain transient.

    .venv/bin/python benchmarks/steady_vs_transient.py [--quick | --tiny] [--out benchmarks/results]
    .venv/bin/python benchmarks/steady_vs_transient.py --replot benchmarks/results/steady_vs_transient.json

Problem and reference: see _common.py (the nonlinear element only). stzjax.steady_state(method="shooting" |
"transient") end to end (Newton iterations included), nonlinear, with the default solver of the regime and a
traced rtol (rtol 1e-4 .. 1e-12, --quick: 1e-8, --tiny: 1e-8 at alpha/w = 3 only; atol = 1e-2 rtol), against
the same reference as the integrator study; plus scipy LSODA on the plain transient (the same number of periods
as steady_state's transient), then the steady period's observables from its final state (one period, stepping to
t*). Error = max(rel. error of the modulus ratio, rel. error of m_hat); time = median of repeated calls after a
warm-up.

Outputs in --out: steady_vs_transient.json (references, every point) and work_precision_paths.png (log error vs
log time per regime). --replot redraws the chart from a saved JSON (this file's or the combined
work_precision.json).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax
import jax.numpy as jnp
import numpy as np

from _common import (ATOL_FACTOR, P_REF, PARAMS_ARR, REGIMES, TARGET, build_problems, condition, document,
                     mode_settings, pyplot, references, regime_of, rel, scipy_period, scipy_solve, timed, write)
from _common import main as cli
from stzjax import solve
from stzjax.results import describe_result


def rtols_for(mode):
    return (1e-4, 1e-6, 1e-8, 1e-10, 1e-12) if mode == "full" else (1e-8,)


# ============================================================================ 2. steady state vs transient
def path_functions(regime):
    solver = solve.default_solver(regime)

    def ss(c, f, rtol, method):
        ctrl = solve.default_controller(regime, rtol, ATOL_FACTOR * rtol)
        out = solve.steady_state(PARAMS_ARR, c, f, kind="nonlinear", method=method, solver=solver,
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
                                   result=describe_result(int(code)) if not ok else "ok"))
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


def plot_paths(points, path):
    plt = pyplot()
    fs = sorted({p["f"] for p in points})
    regimes = [r for r in REGIMES if any(p["alpha_over_w"] == r for p in points)]  # a tiny run has one
    fig, axes = plt.subplots(len(fs), len(regimes), figsize=(5.2 * len(regimes), 4.0 * len(fs)), squeeze=False)
    for i, f in enumerate(fs):
        for j, ratio in enumerate(regimes):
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


def replot(doc, out, prefix):
    plot_paths(doc["paths"], Path(out) / f"{prefix}_paths.png")


# ============================================================================ main
def run(mode, out, problems=None, t_ref=None):
    """The study; writes steady_vs_transient.json and the chart into out and returns the document. problems and
    t_ref: references already computed (by the driver; only the nonlinear ones are used), else computed here."""
    t_start = time.perf_counter() - (0.0 if problems is None else t_ref)  # total_s counts the references
    _, _, reps, reps_sp = mode_settings(mode)
    if problems is None:
        problems, t_ref = build_problems(mode, models=("nonlinear",))
    t0 = time.perf_counter()
    ppts = paths_study(problems, rtols_for(mode), reps, reps_sp)
    t_paths = time.perf_counter() - t0
    print(f"\nsteady state vs transient: {len(ppts)} points in {t_paths:.1f} s")
    for p in ppts:
        print(f"  a/w {p['alpha_over_w']:>6g} f {p['f']:.0e} {p['method']:<26}[{p['solver']:<8}] rtol {p['rtol']:.0e} "
              f"err {p['error']:.1e} {p['time_s'] * 1e3:9.3f} ms  n_rhs {p['n_rhs']:>8d}  {p['result']}")
    plot_paths(ppts, Path(out) / "work_precision_paths.png")
    nonlinear = {k: v for k, v in problems.items() if k[0] == "nonlinear"}
    doc = document(mode, time.perf_counter() - t_start, dict(reference=t_ref, paths=t_paths),
                   target_error=TARGET, p_Pa=P_REF, references=references(nonlinear), paths=ppts)
    return write(out, "steady_vs_transient.json", doc, ", work_precision_paths.png")


def main(argv=None):
    cli(__doc__, argv, "steady_vs_transient", "one tolerance, f = 1e-4 only, fewer repeats (~1 min)", run, replot,
        "one tolerance, alpha/w = 3, f = 1e-4, 1 repeat (a smoke run: seconds)")


if __name__ == "__main__":
    main()
