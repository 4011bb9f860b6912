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
# # 7. Compaction in time: calibrating chi's rate and its spread from a drive staircase (paper Fig. 1(d), beyond the paper)
#
# **What this shows.** The paper measures the pack's thickness under a staircase of rising drive (Fig. 1(d)) and
# does not compute it; its inset shows log-like relaxation after each step. stzjax's chi law (docs/MODEL.md
# section 8) has a rate, $\tau_\chi$ (the relaxation time of $\chi$ at the reference drive $\hat f = 10^{-5}$), and
# a spread of time scales over the pack's regions, $W$ decades (`log10_rate_spread`, section 8b): with one time
# scale ($W = 0$) a step relaxes exponentially, with a spread along a straight line in $\log t$. Here a synthetic
# Fig. 1(d) staircase with a spread is added to the shipped steady curves as a `compaction_time.csv` file, the
# calibration samples $\log_{10}\tau_\chi$ and $W$ with the other parameters, and we check that their 94 % HDIs
# cover the values that made the data; then the single-rate law (`--single-rate`) is fitted to the same data.
#
# The data are **synthetic** (the reconstruction plus a staircase made by `stzjax.synthetic.add_compaction_series`),
# so the truth is known. The series is predicted by the closed-form chi law solved exactly per drive level
# (`stzjax.chi_dynamics.relaxed_chi`), which is first compared here with a diffrax integration of the same law.


# %%
import tempfile
import warnings
from pathlib import Path

import arviz as az
import jax
import numpy as np
import pandas as pd
from scipy.stats import norm
from IPython.display import Image, display
from nbsetup import FAST, fmt, plt, show  # notebooks/nbsetup.py: display helpers

import stzjax
from stzjax import chi_dynamics as cd
from stzjax.calibration import run_calibration
from stzjax.data import load_dataset, write_dataset
from stzjax.synthetic import add_compaction_series, generate_reconstructed
from stzjax.params import STZParams, reconstructed_alpha, reconstructed_condition

warnings.filterwarnings("ignore", category=FutureWarning)
print(f"stzjax {stzjax.__version__}, jax {jax.__version__}, fast mode: {FAST}")


# %% [markdown]
# ## The data: the reconstruction plus a Fig. 1(d) staircase
#
# Ten rising drive levels, each held $10^3$ s, S waves at 0.141 MPa; 16 rows per level (one at each change of
# drive, then log-spaced), noise sd $2\times10^{-6}$ on $\Delta V/V$. The truth: the paper's parameters, the
# reconstruction's $\alpha(p)$, $\log_{10}(\tau_\chi/\mathrm{s}) = 2.3$ and a spread of $W = 3$ decades.


# %%
TRUTH_LOG10_TAU, TRUTH_SPREAD = 2.3, 3.0
base = generate_reconstructed()
alpha = [reconstructed_alpha(p) for p in base.pressures]
ds = add_compaction_series(base, STZParams(), alpha,
                           cd.ChiLaw(log10_tau_chi=TRUTH_LOG10_TAU, log10_rate_spread=TRUTH_SPREAD), p_Pa=0.141e6)
folder = Path(tempfile.mkdtemp(prefix="stzjax_staircase_"))
write_dataset(folder, ds)
print(sorted(p.name for p in folder.iterdir()))
display(pd.read_csv(folder / "compaction_time.csv").head(8))
ds = load_dataset(folder)
print(ds)


# %% [markdown]
# ## The forward model: exact per level, checked against diffrax
#
# `relaxed_chi` inverts the law's time integral per drive level (no step size), in each region of the spread;
# `averaged_history` integrates the same law with diffrax (Kvaerno5, rtol $10^{-12}$). Their difference, for rates
# far faster and far slower than the hold time, is at the reference's tolerance. The single-rate law ($W = 0$) is
# drawn beside: the same steady values, reached in one step of ~1.3 decades of time.


# %%
cond = reconstructed_condition("S", 0.141e6)
ts = ds.compaction_time
plan = cd.series_plan(ts.t_s, ts.f_hat)
drive = cd.series_drive(ts.t_s, ts.f_hat)
fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
rows = []
for log10_tau, spread in (((2.3, 3.0), (2.3, 0.0)) if FAST else ((1.0, 3.0), (2.3, 3.0), (4.0, 3.0), (2.3, 0.0))):
    law = cd.ChiLaw(log10_tau_chi=log10_tau, log10_rate_spread=spread)
    dv, ok = cd.series_dV_rel(STZParams(), cond, law, plan)
    ref = cd.averaged_history(STZParams(), cond, drive, ts.t_s, law, rtol=1e-12, atol=1e-15, max_steps=1 << 17)
    cd.check_history(ref)
    axes[0].plot(ts.t_s, np.asarray(dv), label=rf"$\log_{{10}}\tau_\chi$ = {log10_tau}, $W$ = {spread:g}")
    chi, _ = cd.relaxed_chi(STZParams(), cond, law, plan)
    rows.append({"log10 tau_chi": log10_tau, "W (decades)": spread,
                 "max |chi - chi(diffrax)|": float(np.max(np.abs(chi - ref.chi))),
                 "all converged": bool(np.all(ok)), "diffrax steps": int(ref.n_steps)})
axes[0].plot(ts.t_s, ts.value, "k.", ms=3, label="synthetic data (truth 2.3, W = 3)")
axes[0].set_xlabel("time t (s)")
axes[0].set_ylabel(r"$\Delta V/V$ (dimensionless)")
axes[0].set_title("exact per-level solution of the chi law")
axes[0].legend(fontsize=8)
axes[1].step(ts.t_s, ts.f_hat, where="post", color="C3")
axes[1].set_xlabel("time t (s)")
axes[1].set_ylabel(r"drive $\hat f$ (dimensionless)")
axes[1].set_title("the drive staircase (rows where f_hat changes)")
for ax in axes:
    ax.grid(alpha=0.3)
show(fig)
display(fmt(pd.DataFrame(rows), {"diffrax steps": "{:.0f}"}))


# %% [markdown]
# ## Calibration
#
# The same command as for the steady curves (`stzjax calibrate FOLDER` on the command line): the file's presence
# adds $\log_{10}\tau_\chi \sim \mathrm{Normal}(3, 1.5)$, $W \sim \mathrm{Uniform}(0, 8)$ decades and the series'
# likelihood.


# %%
settings = (dict(num_warmup=50, num_samples=50, num_chains=2, n_restarts=1, map_steps=50, n_curve_draws=20)
            if FAST else dict(num_warmup=1000, num_samples=1000, num_chains=4, n_restarts=16, n_curve_draws=200))
out_dir = Path(tempfile.mkdtemp(prefix="stzjax_staircase_calibration_"))
res = run_calibration(ds, model="closed", out_dir=out_dir, seed=0, progress=False, verbose=False, **settings)
print(res.diagnostics.text())
print(res.fit.verdict())
print("timings (s):", {k: round(v, 1) for k, v in res.timings.items()})


# %%
params0 = STZParams()
truth = {"log10_tau_chi": TRUTH_LOG10_TAU, "log10_rate_spread": TRUTH_SPREAD, "chi0": params0.chi0, "chi1_S": params0.chi1_S, "chi1_P": params0.chi1_P,
         "log10_p0": params0.log10_p0, "log10_epsM": np.log10(params0.epsM)}
cols = ["mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk"]
summ = res.summary.loc[list(truth), cols].copy()
summ["value that made the data"] = list(truth.values())
summ["inside 94% HDI"] = (summ["hdi_3%"] <= summ["value that made the data"]) & (
    summ["value that made the data"] <= summ["hdi_97%"])
display(fmt(summ, {"ess_bulk": "{:.0f}", "r_hat": "{:.3f}"}, default="{:.5g}"))


# %% [markdown]
# ## The series with its posterior bands, every step on a log-time axis, and the rate's posterior against its prior
#
# The right panel is the paper's inset: the change since each step against the time since it, with the fitted
# log-slope per step (the report's table, below, states it with the data's own).


# %%
display(Image(filename=str(res.files["compaction_time"]), width=1000))
report = (out_dir / "report.md").read_text()
print(report[report.index("## Compaction in time"):report.index("## Convergence")])
ax = az.plot_posterior(res.idata, var_names=["log10_tau_chi"], hdi_prob=0.94, ref_val=TRUTH_LOG10_TAU,
                       figsize=(6.5, 3.6), textsize=10)
grid = np.linspace(TRUTH_LOG10_TAU - 0.2, TRUTH_LOG10_TAU + 0.2, 200)
pri = res.spec.priors
ax.plot(grid, norm.pdf(grid, pri.log10_tau_chi_loc, pri.log10_tau_chi_scale), "C3--", label="prior density")
ax.set_xlabel(r"$\log_{10}(\tau_\chi / \mathrm{s})$")
ax.legend(fontsize=8)
show(ax.figure)


# %% [markdown]
# ## The single-rate law on the same data
#
# `stzjax calibrate FOLDER --single-rate` fixes $W = 0$. Each step then relaxes within ~1.3 decades of time, and
# the log-like series is out of its reach: the verdict says so.


# %%
single = run_calibration(ds, model="closed", rate_spread=False, out_dir=Path(tempfile.mkdtemp(prefix="stzjax_single_")),
                         seed=0, progress=False, verbose=False, **settings)
print("with the spread:", res.fit.verdict())
print("single rate:    ", single.fit.verdict())
print(f"MAP log density: {res.map.log_density:.1f} (spread) against {single.map.log_density:.1f} (single rate)")


# %% [markdown]
# ## Your own series
#
# Put `compaction_time.csv` (wave, p_MPa, t_s, f_hat, dV_rel[, sigma]) next to the steady curves; a row at each
# change of drive (f_hat is the drive in force at t_s, 0 = off), the pack at rest at the first row. Format and
# conventions: `data/README.md`; the law and where it goes beyond the paper: `docs/MODEL.md` sections 8 and 8b.
