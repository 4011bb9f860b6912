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
# # 6. Gradients: automatic differentiation vs finite differences, and what each costs
#
# **What this shows.** `jax.grad` through (i) the closed form (paper Eqs. 7-11: softening and compaction) and
# (ii) the nonlinear ODE element (Eqs. 4-5, periodic steady state by shooting in diffrax: $\mu/\mu_0$ and $\hat m$),
# with respect to the calibrated parameters $(\chi_0, \chi_1, \log_{10} p_0, \log_{10}\epsilon_M, \log_{10}\alpha)$,
# checked against central finite differences in a table; then the cost of one gradient by reverse mode
# (`jax.jacrev`, diffrax's default `RecursiveCheckpointAdjoint`), forward mode (`jax.jacfwd` with
# `adjoint=diffrax.ForwardMode()`) and finite differences, timed after compilation. These gradients are what
# the MAP fit and NUTS use. No paper figure corresponds.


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
import time

import diffrax as dfx
import equinox as eqx
from stzjax import closed_form
from stzjax.solve import steady_state

base_params = stzjax.STZParams()
NAMES = ["chi0", "chi1", "log10_p0", "log10_epsM", "log10_alpha"]


def unpack(theta, wave, p):
    """theta = (chi0, chi1 of the wave, log10 p0, log10 epsM, log10 alpha) -> (STZParams, Condition)."""
    chi1_field = (lambda q: q.chi1_S) if wave == "S" else (lambda q: q.chi1_P)
    prm = eqx.tree_at(lambda q: (q.chi0, chi1_field(q), q.log10_p0, q.epsM), base_params,
                      (theta[0], theta[1], theta[2], 10.0 ** theta[3]))
    cond = eqx.tree_at(lambda c: c.alpha, base_condition(wave, p), 10.0 ** theta[4])
    return prm, cond


_conditions = {}


def base_condition(wave, p):
    """The reconstruction's condition (built once, outside any jit: make_condition checks concrete values)."""
    if (wave, p) not in _conditions:
        _conditions[(wave, p)] = stzjax.reconstructed_condition(wave, p)
    return _conditions[(wave, p)]


def theta0(wave, p):
    cond = base_condition(wave, p)
    chi1 = base_params.chi1_S if wave == "S" else base_params.chi1_P
    return jnp.array([base_params.chi0, chi1, base_params.log10_p0, np.log10(base_params.epsM),
                      np.log10(float(cond.alpha))])


def central_fd(fn, theta, rel=1e-5):
    """Central finite differences of a vector function fn (outputs,) -> Jacobian (outputs, len(theta))."""
    cols = []
    for i in range(len(theta)):
        h = rel * max(abs(float(theta[i])), 1e-2)
        e = jnp.zeros_like(theta).at[i].set(h)
        cols.append((np.asarray(fn(theta + e)) - np.asarray(fn(theta - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def compare(jac_ad, jac_fd, outputs):
    rows = []
    for o, out in enumerate(outputs):
        for i, name in enumerate(NAMES):
            a, d = float(jac_ad[o, i]), float(jac_fd[o, i])
            scale = np.max(np.abs(jac_fd[o]))  # relative to the largest entry of the row where an entry is ~0
            rel = abs(a - d) / abs(d) if abs(d) > 1e-8 * scale else np.nan
            rows.append({"output": out, "parameter": name, "autodiff": a, "finite diff.": d,
                         "rel. error": rel, "abs. error / row scale": abs(a - d) / scale})
    return pd.DataFrame(rows)


# %% [markdown]
# ## (i) Closed form: softening and compaction
#
# At $p = 0.141$ MPa and $\hat f = 10^{-5}$ for both waves. Finite differences with relative step $10^{-5}$
# (truncation error ~$10^{-10}$ relative, round-off ~$10^{-11}$).


# %%
f_cf = 1e-5
tables = []
for wave in ("S", "P"):
    th = theta0(wave, 0.141e6)

    def obs(theta, wave=wave):
        prm, cond = unpack(theta, wave, 0.141e6)
        return jnp.stack([closed_form.softening(prm, cond, f_cf), closed_form.compaction(prm, cond, f_cf)])

    jac_ad = np.asarray(jax.jit(jax.jacrev(obs))(th))
    jac_fd = central_fd(jax.jit(obs), th)
    tables.append(compare(jac_ad, jac_fd, [f"{wave}: softening", f"{wave}: compaction"]))
table_cf = pd.concat(tables, ignore_index=True)
display(fmt(table_cf, {"autodiff": "{:.6e}", "finite diff.": "{:.6e}", "rel. error": "{:.1e}",
                               "abs. error / row scale": "{:.1e}"}, na="(exact 0)"))
print(f"largest relative error: {np.nanmax(table_cf['rel. error']):.1e}")


# %% [markdown]
# ## (ii) Nonlinear ODE element: $\mu/\mu_0$ and $\hat m$ of the periodic steady state
#
# S wave, $p = 0.141$ MPa, $\hat f = 2\times10^{-5}$ ($\hat x \approx 0.9$: well into the nonlinear range).
# `steady_state` differentiates the shooting solution by the implicit-function theorem (see `stzjax.solve`).
# The solves run at rtol $10^{-10}$, so finite differences use a larger step ($10^{-4}$ relative) to stay above the
# solver's noise: expect agreement to ~$10^{-5}$ - $10^{-6}$, limited by the finite differences. $\epsilon_M$
# does not enter these two observables (exact zero).


# %%
wave_ss, p_ss, f_ss = "S", 0.141e6, jnp.asarray(2e-5)
th_ss = theta0(wave_ss, p_ss)


def ss_obs(theta, adjoint=None):
    prm, cond = unpack(theta, wave_ss, p_ss)
    ss = steady_state(prm, cond, f_ss, kind="nonlinear", drive="stress", adjoint=adjoint)
    return jnp.stack([ss.modulus_ratio, ss.m_hat])


value = jax.jit(ss_obs)
jac_rev = jax.jit(jax.jacrev(ss_obs))
jac_fwd = jax.jit(jax.jacfwd(lambda th: ss_obs(th, adjoint=dfx.ForwardMode())))
print("mu/mu0, m_hat =", np.asarray(value(th_ss)))
J_rev, J_fwd = np.asarray(jac_rev(th_ss)), np.asarray(jac_fwd(th_ss))
J_fd = central_fd(value, th_ss, rel=1e-4)
table_ss = compare(J_rev, J_fd, ["mu/mu0", "m_hat"])
table_ss["forward mode"] = J_fwd.reshape(-1)
display(fmt(table_ss, {"autodiff": "{:.6e}", "finite diff.": "{:.6e}", "forward mode": "{:.6e}",
                               "rel. error": "{:.1e}", "abs. error / row scale": "{:.1e}"}, na="(exact 0)"))
print(f"reverse vs forward mode, max |difference|: {np.max(np.abs(J_rev - J_fwd)):.1e}")


# %% [markdown]
# ## Cost of one gradient
#
# Time for the full Jacobian of ($\mu/\mu_0$, $\hat m$) with respect to the five parameters, best of 3 after the
# compile call, against one value solve. Finite differences need $2 \times 5 = 10$ solves.


# %%
def best_time(fn, *args, reps=3):
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return min(ts)

t_val = best_time(value, th_ss)
cost = pd.DataFrame([
    {"method": "value only (one steady-state solve)", "time (ms)": 1e3 * t_val},
    {"method": "reverse mode: jax.jacrev, RecursiveCheckpointAdjoint", "time (ms)": 1e3 * best_time(jac_rev, th_ss)},
    {"method": "forward mode: jax.jacfwd, diffrax.ForwardMode()", "time (ms)": 1e3 * best_time(jac_fwd, th_ss)},
    {"method": "central finite differences (10 solves)",
     "time (ms)": 1e3 * best_time(lambda th: central_fd(value, th, rel=1e-4), th_ss, reps=1)},
])
cost["x value"] = cost["time (ms)"] / cost["time (ms)"][0]
display(fmt(cost, default="{:.2f}"))

fig, ax = plt.subplots(figsize=(7.5, 2.8))
ax.barh(cost["method"], cost["time (ms)"], color=["0.6", "C0", "C1", "C3"])
ax.set_xlabel("wall time on this machine's CPU (ms)")
ax.invert_yaxis()
ax.set_title("Cost of the 2 x 5 Jacobian of the nonlinear steady state (after compilation)", fontsize=9)
ax.grid(True, axis="x", alpha=0.3)
show(fig)


# %% [markdown]
# Reverse and forward mode agree to round-off; with five parameters and two outputs both cost a small multiple
# of one solve, and forward mode is the natural choice when parameters are few (the shooting's implicit-function
# gradient makes either mode cheap: no differentiation through Newton iterations). Finite differences cost
# $2n$ solves and are only as accurate as the solver tolerance allows.
