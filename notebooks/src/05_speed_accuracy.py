# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (stzjax)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 5. Speed vs accuracy: work-precision and the fidelity map
#
# **What this shows.** (i) Work-precision: error against wall time for the ways of computing the steady-state
# observables (closed form, diffrax solvers at several tolerances), per regime, and the fastest method reaching
# $10^{-6}$. (ii) The fidelity map: where in (drive $\hat f$, pressure $p$) the closed form (paper Eqs. 7-11) is
# within the data's noise of the nonlinear element, and the rule `stzjax.fidelity.choose_model` that picks the
# cheapest adequate model. Both are loaded from the committed benchmark outputs in `benchmarks/results/` (JSON)
# when present; where a benchmark has not been run this notebook recomputes a small version through the library.
# No paper figure corresponds; this is the basis for the model choices of the other notebooks.


# %%
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from IPython.display import Image, display
from nbsetup import FAST, ROOT, fmt, plt, show, stack_conditions  # notebooks/nbsetup.py: display helpers

import stzjax

print(f"stzjax {stzjax.__version__}, jax {jax.__version__}, fast mode: {FAST}")


# %%
import json
import time

import diffrax as dfx
from stzjax import fidelity, forward
from stzjax.solve import steady_state

params = stzjax.STZParams()
RESULTS = ROOT / "benchmarks" / "results"
wp_path, fid_path = RESULTS / "work_precision.json", RESULTS / "fidelity.json"
print("work_precision.json:", "present" if wp_path.exists() else "absent",
      "| fidelity.json:", "present" if fid_path.exists() else "absent")


# %% [markdown]
# ## Work-precision
#
# From `benchmarks/results/work_precision.json` (written by `benchmarks/work_precision.py`, see its docstring for
# the exact task) when it exists: for the stress-driven S element at $p = 0.141$ MPa, in regimes of
# $\alpha/\omega$ and drive $\hat f$, the relative error of ($\mu/\mu_0$, $\hat m$) over one steady period against
# the wall time, for diffrax solvers and their scipy peers over a range of tolerances. Otherwise a small
# recomputation here: `stzjax.solve.steady_state` (nonlinear element, shooting, end to end) with two diffrax
# solvers at several tolerances (traced, so one compile per solver) against a tight Dopri8 reference, plus the
# closed form (whose error is the linearization error, not a tolerance).


# %%
def best_time(fn, *args, reps=3):
    jax.block_until_ready(fn(*args))  # warm-up: compile
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return min(ts)


if wp_path.exists():
    doc = json.loads(wp_path.read_text())
    source = f"benchmark ({wp_path.name}, {doc.get('mode', '?')} mode, {doc['machine'].get('device', '')})"
    pts = pd.DataFrame([p for p in doc["points"] if p.get("error") is not None])
    target = doc.get("target_error", 1e-6)
    summary = pd.DataFrame(doc.get("summary", []))
    paths = pd.DataFrame(doc.get("paths", []))
    grads = pd.DataFrame(doc.get("gradients", []))
else:
    print("The work-precision benchmark has not been run (benchmarks/results/work_precision.json is absent):"
          " recomputing a small comparison through the library instead.")
    source, target, summary, paths, grads = "recomputed in this notebook", 1e-6, None, None, None
    from stzjax.solve import default_controller

    p = 0.141e6
    omega = float(stzjax.reconstructed_condition("S", p).omega)
    ratios = (3.0,) if FAST else (0.05, 3.0)
    f_batch = jnp.asarray([1e-5, 1e-4]) if not FAST else jnp.asarray([1e-4])
    rtols = (1e-5, 1e-8) if FAST else (1e-4, 1e-6, 1e-8, 1e-10)

    def make(solver):
        def run(cond, f, rtol):
            ctrl = default_controller("nonstiff", rtol, 1e-2 * rtol)
            one = lambda fi: steady_state(params, cond, fi, solver=solver, controller=ctrl)  # noqa: E731
            ss = jax.vmap(one)(f)
            return ss.modulus_ratio, ss.m_hat, ss.result
        return jax.jit(run)

    runs = {"Dopri8": make(dfx.Dopri8()), "Tsit5": make(dfx.Tsit5())}
    closed = jax.jit(jax.vmap(lambda c, fi: forward.observables(params, c, fi, model="closed"), (None, 0)))
    rows = []
    for ratio in ratios:
        cond = stzjax.reconstructed_condition("S", p, alpha=ratio * omega)
        r_ref, m_ref, code = (np.asarray(x) for x in runs["Dopri8"](cond, f_batch, jnp.asarray(1e-12)))
        assert np.all(code == 0)
        rel = lambda r, m: np.maximum(np.abs(r / r_ref - 1), np.abs(m / m_ref - 1))  # noqa: E731
        cl = closed(cond, f_batch)
        e = rel(np.asarray(cl.modulus_ratio), np.asarray(cl.m_hat))
        t = best_time(closed, cond, f_batch) / len(f_batch)
        for j, fj in enumerate(np.asarray(f_batch)):
            rows.append(dict(model="nonlinear", alpha_over_w=ratio, f=float(fj), method="closed form (linear)",
                             rtol=np.nan, error=float(e[j]), time_s=t))
        for name, fn in runs.items():
            for rtol in rtols:
                r, m, code = (np.asarray(x) for x in fn(cond, f_batch, jnp.asarray(rtol)))
                assert np.all(code == 0), code
                e = rel(r, m)
                t = best_time(fn, cond, f_batch, jnp.asarray(rtol)) / len(f_batch)
                for j, fj in enumerate(np.asarray(f_batch)):
                    rows.append(dict(model="nonlinear", alpha_over_w=ratio, f=float(fj),
                                     method=f"steady_state, {name}", rtol=rtol, error=float(e[j]), time_s=t))
    pts = pd.DataFrame(rows)
    print("time: per solve, from a vmapped batch; error: max relative error of (mu/mu0, m_hat) vs Dopri8 at rtol 1e-12")
print(f"source: {source}; {len(pts)} points")


# %%
for model, sub_m in pts.groupby("model", sort=False):
    problems = list(dict.fromkeys(zip(sub_m["alpha_over_w"], sub_m["f"])))
    ncol = min(3, len(problems))
    nrow = int(np.ceil(len(problems) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 3.9 * nrow), squeeze=False, sharey=True)
    methods = list(dict.fromkeys(sub_m["method"]))
    for ax, (ratio, f) in zip(axes.ravel(), problems):
        sub = sub_m[(sub_m["alpha_over_w"] == ratio) & (sub_m["f"] == f)]
        for k, method in enumerate(methods):
            g = sub[sub["method"] == method].sort_values("time_s")
            if len(g):
                ls = "--" if str(method).startswith("scipy") else "-"
                ax.plot(g["time_s"], np.maximum(g["error"].astype(float), 1e-16), ls, marker="o", ms=3.5,
                        color=plt.get_cmap("tab20")(k % 20), label=str(method).split(" [")[0])
        ax.axhline(target, color="k", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{model} element, alpha/w = {ratio:g}, f = {f:.0e}", fontsize=9)
        ax.set_xlabel("wall time per solve (s)")
        ax.grid(True, which="both", alpha=0.25)
    for ax in axes.ravel()[len(problems):]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("relative error (dimensionless)")
    handles, labels_ = axes.ravel()[0].get_legend_handles_labels()
    fig.suptitle(f"Work-precision, {model} element (dotted: target {target:g}; lower left is better) -- {source}",
                 fontsize=10)
    fig.tight_layout()
    fig.legend(handles, labels_, loc="upper center", ncol=min(4, len(labels_)), fontsize=8,
               bbox_to_anchor=(0.5, 0.0), title="solid: diffrax / stzjax; dashed: scipy", title_fontsize=8)
    show(fig)


# %% [markdown]
# **Fastest method reaching a relative error of $10^{-6}$**, per problem (from the benchmark's summary when present):


# %%
if summary is None or len(summary) == 0:
    rows = []
    for (model, ratio, f), sub in pts.groupby(["model", "alpha_over_w", "f"], sort=False):
        ok = sub[sub["error"] <= target].sort_values("time_s")
        rows.append(dict(model=model, alpha_over_w=ratio, f=f,
                         fastest=ok.iloc[0]["method"] if len(ok) else f"none reached {target:g}",
                         fastest_time_s=ok.iloc[0]["time_s"] if len(ok) else np.nan,
                         fastest_rtol=ok.iloc[0]["rtol"] if len(ok) else np.nan))
    summary = pd.DataFrame(rows)
show_cols = [c for c in ("model", "alpha_over_w", "f", "fastest", "fastest_time_s", "fastest_rtol", "default",
                         "default_time_s", "best_scipy", "best_scipy_time_s", "scipy_over_default") if c in summary]
tab = summary[show_cols].copy()
for c in [c for c in show_cols if c in ("fastest", "default", "best_scipy")]:
    tab[c] = [str(v).split(" [")[0] for v in tab[c]]
display(fmt(tab, {"f": "{:.0e}", "fastest_rtol": "{:.0e}", "fastest_time_s": "{:.2e}", "default_time_s": "{:.2e}",
                  "best_scipy_time_s": "{:.2e}", "scipy_over_default": "{:.1f}"}))
if paths is not None and len(paths):
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    meths = list(dict.fromkeys(paths["method"]))
    marks = {r: m for r, m in zip(dict.fromkeys(paths["alpha_over_w"]), "os^vD")}
    for (method, ratio, f), g in paths.groupby(["method", "alpha_over_w", "f"], sort=False):
        g = g.sort_values("time_s")
        ax.plot(g["time_s"], np.maximum(g["error"].astype(float), 1e-16), "--" if "scipy" in method else "-",
                marker=marks.get(ratio, "o"), ms=4, color=f"C{meths.index(method)}",
                label=f"{method}, alpha/w {ratio:g}, f {f:.0e}")
    ax.axhline(target, color="k", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time per steady state (s)")
    ax.set_ylabel("relative error (dimensionless)")
    ax.set_title("Periodic steady state end to end: shooting vs plain transient (benchmark)", fontsize=9)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=6, ncol=2)
    show(fig)
if grads is not None and len(grads):
    print("cost of one Jacobian of (mu/mu0, m_hat) (benchmark; see also notebook 6):")
    gcols = [c for c in ("alpha_over_w", "f", "variant", "time_s", "ratio_to_forward",
                         "max_rel_diff_vs_shooting_reverse") if c in grads]
    display(fmt(grads[gcols], {"f": "{:.0e}", "time_s": "{:.2e}", "max_rel_diff_vs_shooting_reverse": "{:.1e}"}))


# %% [markdown]
# ## Fidelity map: where is the closed form good enough?
#
# From `benchmarks/results/fidelity.json` (written by `benchmarks/fidelity_map.py`): the measured error of the
# closed form against the nonlinear element over $\hat f \in [10^{-7}, 10^{-4}]$ and $p \in [0.05, 3]$ MPa at the
# reconstruction's $\alpha(p)$, for the softening and the compaction, with the noise level of the shipped data as
# a contour (solid) and the rule's boundary `needs_nonlinear` (dashed). Left of the dashed line the closed form is
# used. (The same maps as PNG: `benchmarks/results/fidelity_map_S.png`, `_P.png`.)


# %%
NOISE = {"softening": 2e-3, "compaction": 2e-6}
if fid_path.exists():
    fid = json.loads(fid_path.read_text())
    maps = fid["maps"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True, sharey=True)
    for i, wave in enumerate(("S", "P")):
        mp = maps[wave]
        fgrid, pgrid = np.asarray(mp["f"]), np.asarray(mp["p_Pa"]) / 1e6
        nn = np.asarray(mp["needs_nonlinear"], float)
        for j, obs in enumerate(("softening", "compaction")):
            ax = axes[i, j]
            e = np.log10(np.maximum(np.asarray(mp[obs], float), 1e-16))
            im = ax.pcolormesh(fgrid, pgrid, e, shading="auto", cmap="magma", vmin=e.max() - 8, vmax=e.max())
            ax.contour(fgrid, pgrid, e, levels=[np.log10(NOISE[obs])], colors="c", linewidths=1.6, linestyles="-")
            ax.contour(fgrid, pgrid, nn, levels=[0.5], colors="w", linewidths=1.2, linestyles="--")
            fig.colorbar(im, ax=ax, label=f"log10 |closed - nonlinear| of {obs}")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{wave} waves, {obs} (cyan: noise {NOISE[obs]:g}; white dashed: rule)", fontsize=9)
            if i == 1:
                ax.set_xlabel(r"normalized drive amplitude $\hat f$ (dimensionless)")
            if j == 0:
                ax.set_ylabel("pressure p (MPa)")
    fig.tight_layout()
    show(fig)
    tab = fid["table"]
    display(pd.DataFrame({"log10(alpha/w)": tab["log10_alpha_over_omega"], "G_softening": tab["g_softening"],
                          "G_m_hat": tab["g_m_hat"]}).T.round(3))
else:
    print("benchmarks/results/fidelity.json absent: run `python benchmarks/fidelity_map.py`; "
          "the live check below still runs.")


# %% [markdown]
# The error of the closed form collapses onto $G(\alpha/\omega)\,\kappa\,\hat x^2$ (softening) and
# $G_m(\alpha/\omega)\,\hat x^2$ (relative $\hat m$) for $\hat x = \Omega\hat s/\chi \le 1$; the table above holds
# $G$ at the map's nodes. A live check of that promise at a few random points (the bound must be above the measured
# error wherever it is finite):


# %%
rng = np.random.default_rng(1)
n = 6 if FAST else 24
p_s = 10 ** rng.uniform(np.log10(0.05e6), np.log10(3e6), n)
waves = rng.choice(["S", "P"], n)
f_s = 10 ** rng.uniform(-6.5, -4.5, n)
conds = stack_conditions(*(stzjax.reconstructed_condition(w, jnp.asarray([p])) for w, p in zip(waves, p_s)))
measured = jax.jit(jax.vmap(lambda c, fi: fidelity.closed_form_errors(params, c, fi)))(conds, jnp.asarray(f_s))
bound = jax.jit(jax.vmap(lambda c, fi: fidelity.error_bounds(params, c, fi)))(conds, jnp.asarray(f_s))
chk = pd.DataFrame({"wave": waves, "p (MPa)": p_s / 1e6, "f_hat": f_s, "x_hat": np.asarray(bound["x_hat"]),
                    "softening error": np.asarray(measured["softening"]), "softening bound": np.asarray(bound["softening"]),
                    "compaction error": np.asarray(measured["compaction"]), "compaction bound": np.asarray(bound["compaction"])})
chk["bound holds"] = (chk["softening error"] <= chk["softening bound"]) & (chk["compaction error"] <= chk["compaction bound"])
display(fmt(chk.sort_values("x_hat"), {c: "{:.2e}" for c in chk.columns[2:8]}, na="inf (x_hat > 1)"))
print("model the rule picks for these points at the data's noise:",
      fidelity.choose_model(params, conds, jnp.asarray(f_s), tol=NOISE))
