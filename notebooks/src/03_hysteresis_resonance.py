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
# # 3. Hysteresis loops (paper S-Fig. 3) and resonance curves (paper Fig. 1(b))
#
# **What this shows.** (i) **S-Fig. 3**: the steady stress-strain loops of the strain-driven S-wave element at
# $p = 0.071$ MPa and $\hat f = 10^{-6}, 10^{-5}, 10^{-4}$, linear (ellipses) and nonlinear (bent at large drive);
# the slope of the loop is the softened modulus and its area the energy dissipated per cycle.
# (ii) **Fig. 1(b)**: amplitude against drive frequency of a single-mode resonator (the pack's fundamental S mode)
# whose spring is the STZ element, at rising drive at $p = 0.141$ MPa: the peak moves down (softening) and
# broadens. Both come from `stzjax.solve` (periodic steady states by shooting) through the scenes
# `stzjax.scenes.hysteresis` and `stzjax.scenes.resonance`.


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
from stzjax.resonator import resonance_omega
from stzjax.scenes import hysteresis, resonance

params = stzjax.STZParams()


# %% [markdown]
# ## S-Fig. 3: hysteresis loops


# %%
hyst = hysteresis.compute(params=params, p=0.071e6, f=(1e-6, 1e-5, 1e-4), n=61 if FAST else 301)
show(hysteresis.plot(hyst))


# %%
rows = []
for model in ("linear", "nonlinear"):
    for j, fi in enumerate(hyst.f):
        rows.append({"model": model, "f_hat": fi, "mu/mu0 (first harmonic)": hyst.ratio[model][j],
                     "tan delta": hyst.tan_delta[model][j],
                     "dissipation per cycle (J/m^3)": hyst.dissipation[model][j],
                     "dissipation / (mu0 f_hat^2)": hyst.dissipation[model][j] / (float(
                         stzjax.reconstructed_condition("S", hyst.p).modulus0) * fi**2)})
display(fmt(pd.DataFrame(rows), {"f_hat": "{:.0e}", "dissipation per cycle (J/m^3)": "{:.3e}"}))


# %% [markdown]
# Both elements soften with the drive, mostly through the compactivity $\chi(\hat f)$ of Eq. 10: the linear
# element's loop stays an ellipse whose slope falls and whose normalized area grows. At $\hat f = 10^{-4}$ the
# nonlinear element's loop is no longer an ellipse, and it is *less* soft and less lossy than its linearization
# (larger $\mu/\mu_0$, smaller $\tan\delta$): $m$ saturates near $\pm 1$ (notebooks 1 and 2). The loop area, the
# energy dissipated per cycle, is positive in every case.
#
# ## Fig. 1(b): resonance curves at rising drive


# %%
res = resonance.compute(params=params, p=0.141e6,
                        f=(1e-6, 4e-5) if FAST else (1e-6, 3e-6, 1e-5, 2e-5, 4e-5),
                        n=11 if FAST else 61, kinds=("nonlinear",) if FAST else ("nonlinear", "linear"))
show(resonance.plot(res))


# %%
cond = stzjax.reconstructed_condition("S", res.p)
rows = []
for j, fi in enumerate(res.f):
    k = int(np.argmax(res.strain["nonlinear"][j]))
    w_lin = float(resonance_omega(params, cond, jnp.asarray(fi)))
    rows.append({"f_hat": fi,
                 "peak, nonlinear element (kHz)": res.omega[j, k] / (2 * np.pi) / 1e3,
                 "peak, linear resonator at chi(f) (kHz)": w_lin / (2 * np.pi) / 1e3,
                 "shift of the peak vs f0 (%)": 100 * (res.omega[j, k] / res.omega0 - 1),
                 "peak strain / f_hat": res.strain["nonlinear"][j, k] / fi})
print(f"unperturbed fundamental f0 = v0 / 2L = {res.omega0 / (2 * np.pi) / 1e3:.4f} kHz")
display(fmt(pd.DataFrame(rows), {"f_hat": "{:.0e}", "shift of the peak vs f0 (%)": "{:.2f}"}, default="{:.5g}"))


# %% [markdown]
# The peak frequency falls with the drive (the paper's ~10 % over the experimental range is the square root of a
# ~20 % modulus drop) and the peak broadens. Up to $\hat f \approx 10^{-5}$ the nonlinear resonator peaks where the
# linear resonator with the same $\chi(\hat f)$ does, at a strain equal to $\hat f$ (the drive force is defined that
# way). At the largest drives its peak is higher and at a higher frequency than the linearized one: as in the
# hysteresis loops, the saturation of $m$ makes the element less soft and less lossy than its linearization. (The
# peak is read off the frequency grid, so it is only as fine as that grid.)
