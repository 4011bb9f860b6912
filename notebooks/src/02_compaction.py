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
# # 2. Compaction under S and P waves (paper Fig. 3 and S-Fig. 2)
#
# **What this shows.** The volume change $\Delta V/V = V(\hat f)/V(\hat f\to 0) - 1$ of Eq. 11 against the drive
# $\hat f$ at $p = 0.141$ MPa for shear (S, **Fig. 3**) and compressional (P, **S-Fig. 2**) waves, with the paper's
# parameters ($\epsilon_M = 1.9\times 10^7$). Eq. 11 needs the amplitude $\hat m$ of the STZ orientation $m$:
# the closed form uses the **linear $\hat m$**, which grows without bound and passes 1 at large drive, the
# **nonlinear element** gives the bounded $\hat m$. Both are drawn, with the shipped reconstructed data points
# (synthetic, not measured: `data/README.md`).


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
from stzjax import fidelity, forward
from stzjax.params import reconstructed_alpha
from stzjax.scenes import compaction

params = stzjax.STZParams()


# %% [markdown]
# ## Fig. 3 and S-Fig. 2
#
# `stzjax.scenes.compaction.compute(kinds=("nonlinear",))` evaluates the closed form and the nonlinear element on the
# same grid (top: $\Delta V/V$ on a symmetric-log axis; bottom: $\hat m$).


# %%
scene = compaction.compute(params=params, f_grid=np.logspace(-6, -4, 8 if FAST else 41), kinds=("nonlinear",))
show(compaction.plot(scene))


# %% [markdown]
# ## Linear vs nonlinear $\hat m$, and what it does to $\Delta V/V$
#
# Left: the ratio of the nonlinear to the linear $\hat m$ against the linear $\hat m$: it leaves 1 quadratically
# (the fidelity rule's $G_m\hat x^2$) and falls as $1/\hat m_{\rm lin}$ once the nonlinear $\hat m$ saturates
# near 1. Right: the difference in $\Delta V/V$ between the two, against the noise of the shipped compaction data
# ($2\times 10^{-6}$) and the fidelity rule's bound on it.


# %%
ds = scene.dataset
conds = ds.make_conditions(jnp.asarray(reconstructed_alpha(ds.pressures)))
conds = jax.tree_util.tree_map(lambda x: x[scene.rows], conds)
fg = jnp.asarray(scene.f_grid)
bounds = jax.jit(jax.vmap(jax.vmap(lambda c, fi: fidelity.error_bounds(params, c, fi), (None, 0)), (0, None)))(conds, fg)
m_l, m_n = scene.closed["m_hat"], scene.nonlinear["m_hat"]
dv_l, dv_n = scene.closed["compaction"], scene.nonlinear["compaction"]
waves = [str(ds.conditions.wave[k]) for k in scene.rows]

fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
for j, w in enumerate(waves):
    c = "C0" if w == "S" else "C1"
    ax1.plot(m_l[j], m_n[j] / m_l[j], "o-", color=c, ms=3, label=f"{w} waves")
    ax2.plot(scene.f_grid, np.abs(dv_l[j] - dv_n[j]), color=c, lw=1.8, label=f"{w}: |closed - nonlinear|")
    b = np.asarray(bounds["compaction"][j])
    ax2.plot(scene.f_grid, np.where(np.isfinite(b), b, np.nan), color=c, lw=1.0, ls=":",
             label=f"{w}: fidelity bound (to $\\hat x = 1$)")
ax1.axvline(1.0, color="k", lw=0.8, ls=":")
ax1.set_xscale("log")
ax1.set_xlabel(r"linear $\hat m$ (dimensionless)")
ax1.set_ylabel(r"$\hat m_{\rm nonlinear} / \hat m_{\rm linear}$")
ax1.set_title("the linearization fails as the linear $\\hat m \\to 1$", fontsize=9)
ax2.axhline(2e-6, color="k", lw=0.8, ls="-.", label="noise sd of the shipped data")
ax2.set_xscale("log")
ax2.set_yscale("log")
ax2.set_xlabel(r"normalized drive amplitude $\hat f$ (dimensionless)")
ax2.set_ylabel(r"$|\Delta V/V|$ difference (dimensionless)")
ax2.set_title(f"compaction error of the closed form, p = {ds.conditions.p[scene.rows[0]] / 1e6:g} MPa", fontsize=9)
for a in (ax1, ax2):
    a.grid(True, which="both", alpha=0.25)
    a.legend(fontsize=8)
fig.tight_layout()
show(fig)


# %%
rows = []
for j, w in enumerate(waves):
    for k in (0, len(scene.f_grid) // 2, len(scene.f_grid) - 1):
        rows.append({"wave": w, "f_hat": scene.f_grid[k], "linear m_hat": m_l[j, k], "nonlinear m_hat": m_n[j, k],
                     "dV/V closed (1e-6)": 1e6 * dv_l[j, k], "dV/V nonlinear (1e-6)": 1e6 * dv_n[j, k]})
display(fmt(pd.DataFrame(rows), {"f_hat": "{:.2e}"}))


# %% [markdown]
# **Reading the figures.** At small drive both models give the same compaction ($\hat m \ll 1$: the $\hat m^2$
# term of Eq. 11 is small and the compactivity $\chi(\hat f)$ sets $\Delta V/V$). The ratio
# $\hat m_{\rm nonlinear}/\hat m_{\rm linear}$ is one curve of the linear $\hat m$ for both waves: about 0.97 at
# $\hat m_{\rm lin} = 0.3$ and 0.78 at $\hat m_{\rm lin} = 1$. The difference in $\Delta V/V$ passes the data's noise
# ($2\times 10^{-6}$) near $\hat f \approx 2\times10^{-5}$: a little earlier for P than for S waves, because the
# P element's stress amplitude $M_0\hat f$ is larger. Past $\hat m_{\rm lin} = 1$ the closed form's $\hat m^2$ keeps
# growing while the physical $\hat m$ is capped at 1: at $\hat f = 10^{-4}$ the closed form over-predicts the
# compaction about twofold for S and more than tenfold for P waves (table above).
