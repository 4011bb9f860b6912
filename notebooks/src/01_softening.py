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
# # 1. Acoustic softening under S and P waves (paper Fig. 2 and S-Fig. 1)
#
# **What this shows.** The relative change of the dynamic modulus, $\Delta\mu/\mu = \mu(\hat f)/\mu(\hat f\to 0) - 1$,
# against the normalized drive amplitude $\hat f$, for shear (S, **Fig. 2**) and compressional (P, **S-Fig. 1**)
# waves at the six confining pressures of the shipped dataset, with the paper's parameters
# (`stzjax.STZParams()`: $\chi_0 = 0.065$, $\chi_1 = 0.02$ (S) / $0.013$ (P), $p_0 = 2.2\times 10^{31}$ Pa,
# $\epsilon_0 = 1.5$, $\epsilon_Z = 0.5$).
# Then the **linear closed form** (Eqs. 7-9) is compared with the **nonlinear STZ element** (Eqs. 4-5, periodic
# steady state) over the same range, to see where the linearization stops holding: the amplitude of $x = \Omega s/\chi$
# leaves $|x|\ll 1$ and the linear $\hat m$ approaches (and passes) 1, which the bounded nonlinear $m$ cannot.
#
# The points are the shipped **reconstructed** dataset (`stzjax.data.reconstructed_path()`): the paper prints no data, so these
# are its own model plus noise, not measurements (see `data/README.md`). $\alpha(p)$ and $v_0(p)$ are the
# reconstruction's stated laws (the paper gives no values).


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
from stzjax import forward, fidelity
from stzjax.params import RECON_PRESSURES_MPA
from stzjax.scenes import softening
from stzjax.results import describe_result

params = stzjax.STZParams()  # the paper's parameters
f_lo, f_hi = -6.3, -3.9      # log10 range of f_hat drawn in the figures


# %% [markdown]
# ## Fig. 2 and S-Fig. 1
#
# `stzjax.scenes.softening` draws the least model meeting its tolerance at each point: the closed form where the
# fidelity rule (`stzjax.fidelity`) bounds its error below the tolerance, the nonlinear element elsewhere.


# %%
scene = softening.compute(params=params, f_grid=np.logspace(f_lo, f_hi, 10 if FAST else 120))
show(softening.plot(scene))


# %% [markdown]
# ## Linear vs nonlinear over the same range
#
# `forward.observables(params, cond, f, model=...)` evaluates the closed form (`"closed"`) or the driven
# element's periodic steady state (`model="nonlinear", element="ode"`, scalar `cond` and `f`: `jax.vmap` over both). S and P
# rows go in one batch. The fidelity bound `fidelity.error_bounds` is the rule's promise on the closed form's
# error (infinite past $\hat x = 1$, where the expansion is not trusted).


# %%
p_mpa = np.array((0.071, 2.263) if FAST else RECON_PRESSURES_MPA)
f = jnp.logspace(f_lo, f_hi, 8 if FAST else 33)
conds = stack_conditions(*(stzjax.reconstructed_condition(w, jnp.asarray(p_mpa * 1e6)) for w in ("S", "P")))
labels = [(w, p) for w in ("S", "P") for p in p_mpa]

def on_grid(fn):
    """fn(cond, f) for scalar cond and f, evaluated on (conditions x f) in one compiled call."""
    return jax.jit(jax.vmap(jax.vmap(fn, (None, 0)), (0, None)))(conds, f)

closed = on_grid(lambda c, fi: forward.observables(params, c, fi, model="closed"))
nonlin = on_grid(lambda c, fi: forward.observables(params, c, fi, model="nonlinear", element="ode"))
bounds = on_grid(lambda c, fi: fidelity.error_bounds(params, c, fi))
codes = np.asarray(nonlin.result)
assert np.all(codes == 0), [describe_result(c) for c in np.unique(codes[codes != 0])]
print(f"{codes.size} nonlinear steady states, all solved")


# %%
fg = np.asarray(f)
soft_c, soft_n = 100 * np.asarray(closed.softening), 100 * np.asarray(nonlin.softening)
err, bound = np.abs(soft_c - soft_n), 100 * np.asarray(bounds["softening"])
colors = plt.get_cmap("viridis")(np.linspace(0, 0.9, len(p_mpa)))
fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
for col, wave in enumerate(("S", "P")):
    ax, axe = axes[0, col], axes[1, col]
    for i, (w, p) in enumerate(labels):
        if w != wave:
            continue
        c = colors[list(p_mpa).index(p)]
        ax.plot(fg, soft_c[i], color=c, lw=1.8, label=f"{p:g} MPa")
        ax.plot(fg, soft_n[i], color=c, lw=1.4, ls="--")
        axe.plot(fg, err[i], color=c, lw=1.6)
        axe.plot(fg, np.where(np.isfinite(bound[i]), bound[i], np.nan), color=c, lw=0.9, ls=":")
    axe.axhline(0.2, color="k", lw=0.8, ls="-.", label="noise sd of the shipped data (0.2 %)")
    sym = r"\mu" if wave == "S" else "M"
    ax.set_ylabel(rf"$\Delta {sym}/{sym}$ (%)")
    ax.set_title(f"{'shear (S)' if wave == 'S' else 'compressional (P)'} waves: solid closed form, "
                 "dashed nonlinear element", fontsize=9)
    ax.legend(title="pressure", fontsize=8, title_fontsize=8, loc="lower left")
    axe.set_yscale("log")
    axe.set_ylim(1e-6, 1e2)
    axe.set_ylabel(r"|closed $-$ nonlinear| (% of modulus)")
    axe.set_xlabel(r"normalized drive amplitude $\hat f$ (dimensionless)")
    axe.set_title("error of the closed form (solid) and the fidelity bound (dotted, ends at $\\hat x = 1$)",
                  fontsize=9)
    axe.legend(fontsize=8, loc="upper left")
    for a in (ax, axe):
        a.set_xscale("log")
        a.grid(True, which="both", alpha=0.25)
fig.tight_layout()
show(fig)


# %% [markdown]
# ## Where the linearization stops holding: $\hat m \to 1$
#
# The closed form's $\hat m = \alpha\Omega\hat s/(\chi\sqrt{\alpha^2+\omega^2})$ grows linearly with the drive and
# passes 1; the nonlinear element keeps $|m| \le 1$ (Eq. 4). The two curves part when the linear $\hat m$ is a few
# tenths, at the same drive where the softening curves part above.


# %%
m_c, m_n, x_c = (np.asarray(a) for a in (closed.m_hat, nonlin.m_hat, closed.x_hat))
fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
for col, wave in enumerate(("S", "P")):
    ax = axes[col]
    for i, (w, p) in enumerate(labels):
        if w != wave:
            continue
        c = colors[list(p_mpa).index(p)]
        ax.plot(fg, m_c[i], color=c, lw=1.8, label=f"{p:g} MPa")
        ax.plot(fg, m_n[i], color=c, lw=1.4, ls="--")
    ax.axhline(1.0, color="k", lw=0.8, ls=":", label=r"$|m| = 1$ (bound of the nonlinear model)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"normalized drive amplitude $\hat f$ (dimensionless)")
    ax.set_title(f"{wave} waves: solid linear $\\hat m$, dashed nonlinear element", fontsize=9)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, loc="upper left")
axes[0].set_ylabel(r"amplitude of $m$, $\hat m$ (dimensionless)")
fig.tight_layout()
show(fig)


# %%
def crossing(y, level):
    """First f_hat of the grid where y reaches level (log-log interpolation); NaN if never."""
    above = np.nonzero(y >= level)[0]
    if len(above) == 0:
        return np.nan
    k = above[0]
    if k == 0:
        return fg[0]
    t = (np.log(level) - np.log(y[k - 1])) / (np.log(y[k]) - np.log(y[k - 1]))
    return float(np.exp(np.log(fg[k - 1]) + t * (np.log(fg[k]) - np.log(fg[k - 1]))))

rows = []
for i, (w, p) in enumerate(labels):
    rows.append({"wave": w, "p (MPa)": p,
                 "f_hat at linear m_hat = 0.3": crossing(m_c[i], 0.3),
                 "f_hat at linear m_hat = 1": crossing(m_c[i], 1.0),
                 "f_hat at x_hat = 1": crossing(x_c[i], 1.0),
                 "f_hat where |error| > 0.2 %": crossing(np.maximum(err[i], 1e-30), 0.2),
                 "max |error| (%)": float(err[i].max())})
table = pd.DataFrame(rows)
display(fmt(table, {c: "{:.2e}" for c in table.columns[2:6]}))


# %% [markdown]
# **Reading the table.** The closed form's softening error stays below the noise of the data (0.2 % of the modulus)
# until the linear $\hat m$ is a few tenths (0.3 comes first in every row); at low pressure
# ($\Omega = \epsilon_0/(\epsilon_Z p)$ is large) that happens inside the experimental drive range
# $10^{-6}$ - $10^{-4}$, at high pressure only at its top or beyond it. At the same $\hat f$ the P-wave element is
# further from linear than the S-wave element: its stress amplitude $M_0\hat f$ is larger ($M_0 \approx 2.9\,\mu_0$).
#
# Past $\hat m \approx 1$ the two models differ qualitatively: the closed form keeps softening, monotonically,
# while the nonlinear element's softening saturates and at low pressure even reverses (the modulus recovers at the
# largest drives): $m$ is capped at $\pm 1$ and the STZ flow $\sinh x - m\cosh x$ no longer follows the stress
# linearly. The shipped data points were made with the closed form, so at low pressure the top of their drive range
# lies where the two models differ by several per cent. Choosing per point between the two is what
# `stzjax.fidelity.choose_model` and the softening scene do.
