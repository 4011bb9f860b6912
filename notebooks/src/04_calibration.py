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
# # 4. Calibration on the shipped dataset (paper Fig. 4: $\alpha(p)$)
#
# **What this shows.** A Bayesian calibration (numpyro NUTS, started from an optax MAP fit) of the closed-form STZ
# model to the shipped dataset: posterior summary and convergence diagnostics, the data with posterior predictive
# bands, the STZ rate **$\alpha(p)$ with its 94 % HDI (Fig. 4)**, the posterior of the global parameters, and
# which parameters the data identify. The last section shows how to bring your own measured curves.
#
# The shipped data are **reconstructed, not measured** (the paper prints no data): the paper's model at its
# parameters plus noise. A calibration should therefore give back those parameters, which is checked below.
# All of it is `stzjax.calibration.run_calibration`; this notebook only displays its results.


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
import tempfile
import warnings

import arviz as az
import stzjax.data
from stzjax.calibration import build_spec, fit_map, run_calibration
from stzjax.params import reconstructed_alpha

warnings.filterwarnings("ignore", category=FutureWarning)
settings = (dict(num_warmup=60, num_samples=60, num_chains=2, n_restarts=2, map_steps=300, n_curve_draws=30) if FAST
            else dict(num_warmup=1000, num_samples=1000, num_chains=4, n_restarts=32, n_curve_draws=200))
out_dir = Path(tempfile.mkdtemp(prefix="stzjax_calibration_"))
print(settings)


# %%
res = run_calibration(None, model="closed", out_dir=out_dir, alpha_law="power", seed=0, progress=False,
                      verbose=False, **settings)
print(res.diagnostics.text())
print("timings (s):", {k: round(v, 1) for k, v in res.timings.items()})


# %% [markdown]
# ## Posterior summary
#
# Means, sds and 94 % HDIs (arviz), with R-hat and effective sample sizes. The last column is the value that made
# the synthetic data (the paper's parameters and the reconstruction's $\alpha(p)$ law).


# %%
params0 = stzjax.STZParams()
data = res.spec.data
truth = {"chi0": params0.chi0, "chi1_S": params0.chi1_S, "chi1_P": params0.chi1_P,
         "log10_p0": params0.log10_p0, "log10_epsM": np.log10(params0.epsM),
         # the power law's reference pressure is the geometric mean of the dataset's pressures
         "log10_alpha_ref": float(np.log10(reconstructed_alpha(data.p_ref))), "alpha_n": 0.5}
alpha_rows = [name for name in res.summary.index if name.startswith("log10_alpha[")]  # one per pressure, in order
for name, la in zip(alpha_rows, np.log10(np.asarray(reconstructed_alpha(data.pressures)))):
    truth[name] = float(la)
cols = ["mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk", "ess_tail"]
summ = res.summary[[c for c in cols if c in res.summary.columns]].copy()
summ["value that made the data"] = [truth.get(name, np.nan) for name in summ.index]
summ["inside 94% HDI"] = (summ["hdi_3%"] <= summ["value that made the data"]) & (
    summ["value that made the data"] <= summ["hdi_97%"])
display(fmt(summ, {"ess_bulk": "{:.0f}", "ess_tail": "{:.0f}", "r_hat": "{:.3f}"}, default="{:.5g}"))


# %% [markdown]
# ## Data and posterior predictive bands
#
# Dark band: 94 % of the posterior mean curve; light band: 94 % predictive (mean plus noise). Figures written by
# `run_calibration` (`out_dir`).


# %%
for key in ("softening", "compaction"):
    if key in res.files:
        display(Image(filename=str(res.files[key]), width=900))


# %% [markdown]
# ## Fig. 4: $\alpha(p)$ with its 94 % HDI
#
# The grey lines are the drive frequency $\omega(p) = \pi v_0/L$ of each wave and $3\omega$: where $\alpha \gg \omega$
# the softening no longer depends on $\alpha$ ($\mu/\mu_0 \to 1/(1+\kappa)$ as $\omega/\alpha\to 0$), so the data can
# only bound $\alpha$ from below there.


# %%
display(Image(filename=str(res.files["alpha_of_p"]), width=600))


# %% [markdown]
# ## Posterior of the global parameters


# %%
globals_ = ["chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM"]
axes = az.plot_posterior(res.idata, var_names=globals_, hdi_prob=0.94, ref_val={k: [{"ref_val": truth[k]}] for k in globals_},
                         figsize=(14, 6.5), textsize=10)
show(np.ravel(axes)[0].figure)
display(Image(filename=str(res.files["pairs"]), width=700))


# %% [markdown]
# ## Identifiability
#
# Posterior sd over prior sd per parameter (`res.identifiability`): below 0.1 the data pin the parameter down, above
# 0.5 the posterior is mostly the prior.


# %%
ident = pd.DataFrame(res.identifiability)[["parameter", "prior_sd", "posterior_sd", "ratio", "verdict"]]
display(fmt(ident))
post = res.idata.posterior
draws = np.column_stack([post[k].values.reshape(-1) for k in globals_])
print("posterior correlation of the global parameters:")
display(pd.DataFrame(np.corrcoef(draws.T), index=globals_, columns=globals_).round(2))


# %% [markdown]
# **What the data identify, and what not.**
#
# - Every parameter's posterior is far narrower than its prior here (ratio well below 0.1): six pressures, two
#   waves and the compaction curves together pin all of them down. That is what synthetic data made by the same
#   model with small noise allow; measured data (model error, fewer pressures, no compaction) will be harder.
# - They are not determined independently. The correlations above (and the pair plot) show $\chi_0$ strongly
#   anti-correlated with $\chi_1^S$ (the softening depends on $\chi(\hat f) = \chi_0 + \chi_1\tanh(\cdot)$ through
#   $e^{-1/\chi}$, so a larger $\chi_0$ with a smaller $\chi_1$ keeps the high-drive softening), with $p_0$ (which
#   sets the drive at which $\chi$ rises: $(p_0/p)^{1/6}\hat f$ in Eq. 10) and with $\epsilon_M$ (the compaction
#   scales as $\Lambda^2\epsilon_M$ with $\Lambda = 2e^{-1/\chi}$). In this run $\chi_0$, $\chi_1^S$ and $\chi_1^P$ miss
#   their marginal 94 % HDIs by about two sd each, all along that correlation (one shift along the long axis of the
#   posterior, which one noise realization can produce); simulation-based calibration (`benchmarks/sbc.py`) is the
#   check that the intervals have the right coverage on average.
# - $\epsilon_M$ enters only the compaction, which the shipped data have at one pressure only.
# - $\alpha(p)$ is identified where it is comparable to the drive frequency (here $\alpha/\omega_S$ runs from about
#   0.4 to 6). Where $\alpha \gg \omega$ the softening becomes independent of $\alpha$ ($\mu/\mu_0 \to 1/(1+\kappa)$) and
#   the data give only a lower bound: the library then marks it "bounded below only", and the power law
#   ($\alpha_{\rm ref}$, $n$) carries the information across pressures. `alpha_law="free"` shows each pressure on
#   its own.
# - The "bring your own curves" example below shows the other extreme: with shear softening only, $\chi_1^P$ and
#   $\epsilon_M$ stay where the prior puts them: the data say nothing about them.
# - The paper fitted by hand and reports no uncertainties; these intervals are for the reconstruction's noise
#   (0.2 % on the softening, $2\times10^{-6}$ on $\Delta V/V$), not for the real experiment.


# %% [markdown]
# ## Bring your own measured curves
#
# A dataset is a folder of CSV files plus `metadata.json` (format: `data/README.md`). Columns carry their units:
# pressure in MPa, wave speed in m/s, modulus change and volume change as **fractions** (not percent), drive as the
# normalized $\hat f$. Below, a folder is written from plain text; as a stand-in for your measurements it holds a
# subset of the shipped reconstruction (S waves at two pressures), and its metadata says so.


# %%
import json

shipped = stzjax.data.load_dataset(stzjax.data.reconstructed_path())
mine = Path(tempfile.mkdtemp(prefix="my_data_"))
keep = [0.141e6, 0.566e6]
cond_lines = ["wave,p_MPa,v0_m_per_s"]
for w, p, v0 in zip(shipped.conditions.wave, shipped.conditions.p, shipped.conditions.v0):
    if w == "S" and any(np.isclose(p, keep)):
        cond_lines.append(f"{w},{p / 1e6:g},{v0:.6g}")
soft_lines = ["wave,p_MPa,f_hat,dmod_rel,sigma"]
s = shipped.softening
for w, p, fh, y, sd in zip(s.wave, s.p, s.f_hat, s.value, s.sigma):
    if w == "S" and any(np.isclose(p, keep)):
        soft_lines.append(f"{w},{p / 1e6:g},{fh:.6g},{y:.6g},{sd:g}")
(mine / "conditions.csv").write_text("\n".join(cond_lines) + "\n")
(mine / "softening.csv").write_text("\n".join(soft_lines) + "\n")
(mine / "metadata.json").write_text(json.dumps({
    "L_mm": 18.5, "rho_kg_per_m3": 2400.0, "grain_diameter_mm": 0.7,
    "provenance": "Example only: a subset of the shipped reconstruction (S, 0.141 and 0.566 MPa), "
                  "standing in for measured curves.",
    "synthetic": True, "generator": None}, indent=1))
print((mine / "conditions.csv").read_text())
print("\n".join((mine / "softening.csv").read_text().splitlines()[:5]), "\n...")
my_ds = stzjax.data.load_dataset(mine)
print(my_ds)


# %% [markdown]
# The loader validates everything and lists every problem it finds with file, column and row. Here the softening
# column was typed in percent and one pressure does not match a row of `conditions.csv`:


# %%
bad = Path(tempfile.mkdtemp(prefix="bad_data_"))
for name in ("conditions.csv", "metadata.json"):
    (bad / name).write_text((mine / name).read_text())
lines = (mine / "softening.csv").read_text().splitlines()
wrong = [lines[0]]
for i, line in enumerate(lines[1:]):
    w, p, fh, y, sd = line.split(",")
    y = str(100 * float(y)) if i < 2 else y          # percent instead of a fraction
    p = "0.2" if i == 3 else p                         # a pressure with no condition row
    wrong.append(",".join([w, p, fh, y, sd]))
(bad / "softening.csv").write_text("\n".join(wrong) + "\n")
try:
    stzjax.data.load_dataset(bad)
except stzjax.data.DataError as e:
    print(type(e).__name__ + ":\n" + str(e))


# %% [markdown]
# A valid folder calibrates like the shipped one: `run_calibration(path, out_dir=...)` in Python or
# `stzjax calibrate path --out results/mine` on the command line. A quick MAP fit (free $\alpha$ per pressure)
# of the example folder:


# %%
m = fit_map(build_spec(mine, "closed", alpha_law="free"), n_restarts=4 if FAST else 16, seed=0)
print(m.table())


# %% [markdown]
# This folder has shear softening only: no P-wave curves and no compaction. The fit therefore leaves $\chi_1^P$ and
# $\epsilon_M$ at the mode of their priors (0.015 and $10^7$): the data carry no information on them, and a NUTS run
# on this folder would return their priors. Add the curves that constrain a parameter before reading its value.


# %% [markdown]
# ## The nonlinear model (the element's table)
#
# `model="nonlinear"` replaces the closed form by the periodic steady state of the nonlinear STZ element (Eqs. 4-5),
# read from its Chebyshev table (`stzjax.element_table`, error $\le 2\times10^{-5}$ against direct diffrax solves;
# direct solves at every NUTS step would take days). After sampling, `run_calibration` re-solves every data point
# directly at the posterior median and reports the largest difference.
#
# The shipped data were made by the **closed form**, which at the largest drives softens much more than the
# nonlinear element (P waves at 0.071 MPa, $\hat f = 10^{-4}$: about $-30\,\%$ against $-2.5\,\%$). The nonlinear
# model cannot follow those points, so its posterior is pulled off the values that made the data: a model
# mismatch that the MAP log densities make plain, not a sampler failure (the tests recover the truth with the
# nonlinear model on data made by the element).


# %%
res_nl = run_calibration(None, model="nonlinear", out_dir=out_dir / "nonlinear", alpha_law="power", seed=0,
                         progress=False, verbose=False, figures=False, **settings)
print(res_nl.diagnostics.text())
print("timings (s):", {k: round(v, 1) for k, v in res_nl.timings.items()})
chk = res_nl.element_check
print(f"table vs direct element solves at the posterior median ({chk['n_points']} points): "
      f"max |d softening| {chk['max_abs_softening']:.2e} ({chk['max_softening_in_sd']:.4f} noise sd), "
      f"max |d compaction| {chk['max_abs_compaction']:.2e}")
print(f"MAP log density: closed form {res.map.log_density:.1f}, nonlinear element {res_nl.map.log_density:.1f}")


# %%
rows = []
for name in ("chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM", "log10_alpha_ref", "alpha_n"):
    c, n = res.nuts.samples[name].reshape(-1), res_nl.nuts.samples[name].reshape(-1)
    rows.append({"parameter": name, "value that made the data": truth[name], "closed form: mean": c.mean(),
                 "closed form: sd": c.std(), "nonlinear: mean": n.mean(), "nonlinear: sd": n.std()})
display(fmt(pd.DataFrame(rows).set_index("parameter"), default="{:.4g}"))
