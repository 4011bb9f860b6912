"""Build (and optionally execute) the stzjax notebooks.

    .venv/bin/python notebooks/build.py              # write 01_softening.ipynb ... 06_gradients.ipynb (no outputs)
    .venv/bin/python notebooks/build.py --execute    # write them and run them in full mode (STZJAX_FAST unset),
                                                     # so that the committed files carry their outputs (PNG inline)
    .venv/bin/python notebooks/build.py --execute --only 03 05   # only some notebooks
    .venv/bin/python notebooks/build.py --execute --fast         # quick look (STZJAX_FAST=1); do not commit that

Every notebook's cells are defined here (nbformat v4), so a change is made in one place and the
.ipynb files are regenerated. The notebooks use the public API of stzjax only: no physics is
written in a notebook (tests/test_notebooks.py checks the code cells for it). tests/test_notebooks.py
re-executes each notebook with nbclient in fast mode (STZJAX_FAST=1: small grids and sample counts).
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
KERNEL = "python3"
CELL_TIMEOUT_S = 1800  # full mode (the calibration cell runs 4 chains of 2000 NUTS steps)


def md(text: str):
    return new_markdown_cell(textwrap.dedent(text).strip("\n"))


def code(text: str):
    return new_code_cell(textwrap.dedent(text).strip("\n"))


# Shared first code cell: imports, the fast-mode switch and a figure display helper (no physics).
SETUP = '''
import os
import io
from pathlib import Path

import numpy as np
import pandas as pd
import matplotlib

matplotlib.use("Agg")  # figures are rendered to PNG and displayed inline by show()
import matplotlib.pyplot as plt
from IPython.display import Image, Markdown, display

import jax
import jax.numpy as jnp
import stzjax

FAST = os.environ.get("STZJAX_FAST") == "1"  # the test suite sets STZJAX_FAST=1: small grids, few samples
ROOT = Path.cwd().resolve()
while not (ROOT / "pyproject.toml").exists() and ROOT != ROOT.parent:
    ROOT = ROOT.parent
pd.set_option("display.precision", 4)
pd.set_option("display.width", 140)


def show(fig, dpi=90):
    """Display a matplotlib figure inline as a PNG and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    display(Image(data=buf.getvalue(), format="png"))


def fmt(df, formats=None, default="{:.4g}", na="-"):
    """A copy of df with numeric columns as text (formats: column -> format string) for display."""
    out, formats = df.copy(), formats or {}
    for col in out.columns:
        if pd.api.types.is_numeric_dtype(out[col]) and not pd.api.types.is_bool_dtype(out[col]):
            f = formats.get(col, default)
            out[col] = [f.format(v) if np.isfinite(v) else na for v in out[col].astype(float)]
    return out


def stack_conditions(*conds):
    """Concatenate batched stzjax Conditions (S and P rows in one batch: is_p is a float leaf)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate([jnp.atleast_1d(x) for x in xs]), *conds)


print(f"stzjax {stzjax.__version__}, jax {jax.__version__}, fast mode: {FAST}")
'''


# ============================================================================ 01 softening
NB01 = [
    md(r'''
    # 1. Acoustic softening under S and P waves (paper Fig. 2 and S-Fig. 1)

    **What this shows.** The relative change of the dynamic modulus, $\Delta\mu/\mu = \mu(\hat f)/\mu(\hat f\to 0) - 1$,
    against the normalized drive amplitude $\hat f$, for shear (S, **Fig. 2**) and compressional (P, **S-Fig. 1**)
    waves at the six confining pressures of the shipped dataset, with the paper's parameters
    (`stzjax.STZParams()`: $\chi_0 = 0.065$, $\chi_1 = 0.02$ (S) / $0.013$ (P), $p_0 = 2.2\times 10^{31}$ Pa,
    $\epsilon_0 = 1.5$, $\epsilon_Z = 0.5$).
    Then the **linear closed form** (Eqs. 7-9) is compared with the **nonlinear STZ element** (Eqs. 4-5, periodic
    steady state) over the same range, to see where the linearization stops holding: the amplitude of $x = \Omega s/\chi$
    leaves $|x|\ll 1$ and the linear $\hat m$ approaches (and passes) 1, which the bounded nonlinear $m$ cannot.

    The points are the shipped **reconstructed** dataset (`data/reconstructed`): the paper prints no data, so these
    are its own model plus noise, not measurements (see `data/README.md`). $\alpha(p)$ and $v_0(p)$ are the
    reconstruction's stated laws (the paper gives no values).
    '''),
    code(SETUP),
    code('''
    from stzjax import forward, fidelity
    from stzjax.params import RECON_PRESSURES_MPA
    from stzjax.scenes import softening
    from stzjax.solve import describe_result

    params = stzjax.STZParams()  # the paper's parameters
    f_lo, f_hi = -6.3, -3.9      # log10 range of f_hat drawn in the figures
    '''),
    md(r'''
    ## Fig. 2 and S-Fig. 1

    `stzjax.scenes.softening` draws the least model meeting its tolerance at each point: the closed form where the
    fidelity rule (`stzjax.fidelity`) bounds its error below the tolerance, the nonlinear element elsewhere.
    '''),
    code('''
    scene = softening.compute(params=params, f_grid=np.logspace(f_lo, f_hi, 10 if FAST else 120))
    show(softening.plot(scene))
    '''),
    md(r'''
    ## Linear vs nonlinear over the same range

    `forward.observables(params, cond, f, model=...)` evaluates the closed form (`"closed"`) or the driven
    element's periodic steady state (`"nonlinear-ode"`, scalar `cond` and `f`: `jax.vmap` over both). S and P
    rows go in one batch. The fidelity bound `fidelity.error_bounds` is the rule's promise on the closed form's
    error (infinite past $\hat x = 1$, where the expansion is not trusted).
    '''),
    code('''
    p_mpa = np.array((0.071, 2.263) if FAST else RECON_PRESSURES_MPA)
    f = jnp.logspace(f_lo, f_hi, 8 if FAST else 33)
    conds = stack_conditions(*(stzjax.reconstructed_condition(w, jnp.asarray(p_mpa * 1e6)) for w in ("S", "P")))
    labels = [(w, p) for w in ("S", "P") for p in p_mpa]

    def on_grid(fn):
        """fn(cond, f) for scalar cond and f, evaluated on (conditions x f) in one compiled call."""
        return jax.jit(jax.vmap(jax.vmap(fn, (None, 0)), (0, None)))(conds, f)

    closed = on_grid(lambda c, fi: forward.observables(params, c, fi, model="closed"))
    nonlin = on_grid(lambda c, fi: forward.observables(params, c, fi, model="nonlinear-ode"))
    bounds = on_grid(lambda c, fi: fidelity.error_bounds(params, c, fi))
    codes = np.asarray(nonlin.result)
    assert np.all(codes == 0), [describe_result(c) for c in np.unique(codes[codes != 0])]
    print(f"{codes.size} nonlinear steady states, all solved")
    '''),
    code(r'''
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
    '''),
    md(r'''
    ## Where the linearization stops holding: $\hat m \to 1$

    The closed form's $\hat m = \alpha\Omega\hat s/(\chi\sqrt{\alpha^2+\omega^2})$ grows linearly with the drive and
    passes 1; the nonlinear element keeps $|m| \le 1$ (Eq. 4). The two curves part when the linear $\hat m$ is a few
    tenths, at the same drive where the softening curves part above.
    '''),
    code(r'''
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
    '''),
    code(r'''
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
    '''),
    md(r'''
    **Reading the table.** The closed form's softening error stays below the noise of the data (0.2 % of the modulus)
    until the linear $\hat m$ is a few tenths (0.3 comes first in every row); at low pressure
    ($\Omega = \epsilon_0/(\epsilon_Z p)$ is large) that happens inside the experimental drive range
    $10^{-6}$ - $10^{-4}$, at high pressure only at its top or beyond it. At the same $\hat f$ the P-wave element is
    further from linear than the S-wave element: its stress amplitude $M_0\hat f$ is larger ($M_0 \approx 2.9\,\mu_0$).

    Past $\hat m \approx 1$ the two models differ qualitatively: the closed form keeps softening, monotonically,
    while the nonlinear element's softening saturates and at low pressure even reverses (the modulus recovers at the
    largest drives): $m$ is capped at $\pm 1$ and the STZ flow $\sinh x - m\cosh x$ no longer follows the stress
    linearly. The shipped data points were made with the closed form, so at low pressure the top of their drive range
    lies where the two models differ by several per cent. Choosing per point between the two is what
    `stzjax.fidelity.choose_model` and the softening scene do.
    '''),
]


# ============================================================================ 02 compaction
NB02 = [
    md(r'''
    # 2. Compaction under S and P waves (paper Fig. 3 and S-Fig. 2)

    **What this shows.** The volume change $\Delta V/V = V(\hat f)/V(\hat f\to 0) - 1$ of Eq. 11 against the drive
    $\hat f$ at $p = 0.141$ MPa for shear (S, **Fig. 3**) and compressional (P, **S-Fig. 2**) waves, with the paper's
    parameters ($\epsilon_M = 1.9\times 10^7$). Eq. 11 needs the amplitude $\hat m$ of the STZ orientation $m$:
    the closed form uses the **linear $\hat m$**, which grows without bound and passes 1 at large drive, the
    **nonlinear element** gives the bounded $\hat m$. Both are drawn, with the shipped reconstructed data points
    (synthetic, not measured: `data/README.md`).
    '''),
    code(SETUP),
    code('''
    from stzjax import fidelity, forward
    from stzjax.params import reconstructed_alpha
    from stzjax.scenes import compaction

    params = stzjax.STZParams()
    '''),
    md(r'''
    ## Fig. 3 and S-Fig. 2

    `stzjax.scenes.compaction.compute(nonlinear=True)` evaluates the closed form and the nonlinear element on the
    same grid (top: $\Delta V/V$ on a symmetric-log axis; bottom: $\hat m$).
    '''),
    code('''
    scene = compaction.compute(params=params, f_grid=np.logspace(-6, -4, 8 if FAST else 41), nonlinear=True)
    show(compaction.plot(scene))
    '''),
    md(r'''
    ## Linear vs nonlinear $\hat m$, and what it does to $\Delta V/V$

    Left: the ratio of the nonlinear to the linear $\hat m$ against the linear $\hat m$: it leaves 1 quadratically
    (the fidelity rule's $G_m\hat x^2$) and falls as $1/\hat m_{\rm lin}$ once the nonlinear $\hat m$ saturates
    near 1. Right: the difference in $\Delta V/V$ between the two, against the noise of the shipped compaction data
    ($2\times 10^{-6}$) and the fidelity rule's bound on it.
    '''),
    code(r'''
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
    '''),
    code(r'''
    rows = []
    for j, w in enumerate(waves):
        for k in (0, len(scene.f_grid) // 2, len(scene.f_grid) - 1):
            rows.append({"wave": w, "f_hat": scene.f_grid[k], "linear m_hat": m_l[j, k], "nonlinear m_hat": m_n[j, k],
                         "dV/V closed (1e-6)": 1e6 * dv_l[j, k], "dV/V nonlinear (1e-6)": 1e6 * dv_n[j, k]})
    display(fmt(pd.DataFrame(rows), {"f_hat": "{:.2e}"}))
    '''),
    md(r'''
    **Reading the figures.** At small drive both models give the same compaction ($\hat m \ll 1$: the $\hat m^2$
    term of Eq. 11 is small and the compactivity $\chi(\hat f)$ sets $\Delta V/V$). The ratio
    $\hat m_{\rm nonlinear}/\hat m_{\rm linear}$ is one curve of the linear $\hat m$ for both waves: about 0.97 at
    $\hat m_{\rm lin} = 0.3$ and 0.78 at $\hat m_{\rm lin} = 1$. The difference in $\Delta V/V$ passes the data's noise
    ($2\times 10^{-6}$) near $\hat f \approx 2\times10^{-5}$: a little earlier for P than for S waves, because the
    P element's stress amplitude $M_0\hat f$ is larger. Past $\hat m_{\rm lin} = 1$ the closed form's $\hat m^2$ keeps
    growing while the physical $\hat m$ is capped at 1: at $\hat f = 10^{-4}$ the closed form over-predicts the
    compaction about twofold for S and more than tenfold for P waves (table above).
    '''),
]


# ============================================================================ 03 hysteresis + resonance
NB03 = [
    md(r'''
    # 3. Hysteresis loops (paper S-Fig. 3) and resonance curves (paper Fig. 1(b))

    **What this shows.** (i) **S-Fig. 3**: the steady stress-strain loops of the strain-driven S-wave element at
    $p = 0.071$ MPa and $\hat f = 10^{-6}, 10^{-5}, 10^{-4}$, linear (ellipses) and nonlinear (bent at large drive);
    the slope of the loop is the softened modulus and its area the energy dissipated per cycle.
    (ii) **Fig. 1(b)**: amplitude against drive frequency of a single-mode resonator (the pack's fundamental S mode)
    whose spring is the STZ element, at rising drive at $p = 0.141$ MPa: the peak moves down (softening) and
    broadens. Both come from `stzjax.solve` (periodic steady states by shooting) through the scenes
    `stzjax.scenes.hysteresis` and `stzjax.scenes.resonance`.
    '''),
    code(SETUP),
    code('''
    from stzjax.resonator import resonance_omega
    from stzjax.scenes import hysteresis, resonance

    params = stzjax.STZParams()
    '''),
    md('''
    ## S-Fig. 3: hysteresis loops
    '''),
    code('''
    hyst = hysteresis.compute(params=params, p=0.071e6, f=(1e-6, 1e-5, 1e-4), n=61 if FAST else 301)
    show(hysteresis.plot(hyst))
    '''),
    code(r'''
    rows = []
    for model in ("linear", "nonlinear"):
        for j, fi in enumerate(hyst.f):
            rows.append({"model": model, "f_hat": fi, "mu/mu0 (first harmonic)": hyst.ratio[model][j],
                         "tan delta": hyst.tan_delta[model][j],
                         "dissipation per cycle (J/m^3)": hyst.dissipation[model][j],
                         "dissipation / (mu0 f_hat^2)": hyst.dissipation[model][j] / (float(
                             stzjax.reconstructed_condition("S", hyst.p).modulus0) * fi**2)})
    display(fmt(pd.DataFrame(rows), {"f_hat": "{:.0e}", "dissipation per cycle (J/m^3)": "{:.3e}"}))
    '''),
    md(r'''
    Both elements soften with the drive, mostly through the compactivity $\chi(\hat f)$ of Eq. 10: the linear
    element's loop stays an ellipse whose slope falls and whose normalized area grows. At $\hat f = 10^{-4}$ the
    nonlinear element's loop is no longer an ellipse, and it is *less* soft and less lossy than its linearization
    (larger $\mu/\mu_0$, smaller $\tan\delta$): $m$ saturates near $\pm 1$ (notebooks 1 and 2). The loop area, the
    energy dissipated per cycle, is positive in every case.

    ## Fig. 1(b): resonance curves at rising drive
    '''),
    code('''
    res = resonance.compute(params=params, p=0.141e6,
                            f=(1e-6, 4e-5) if FAST else (1e-6, 3e-6, 1e-5, 2e-5, 4e-5),
                            n=11 if FAST else 61, models=("nonlinear",) if FAST else ("nonlinear", "linear"))
    show(resonance.plot(res))
    '''),
    code(r'''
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
    '''),
    md(r'''
    The peak frequency falls with the drive (the paper's ~10 % over the experimental range is the square root of a
    ~20 % modulus drop) and the peak broadens. Up to $\hat f \approx 10^{-5}$ the nonlinear resonator peaks where the
    linear resonator with the same $\chi(\hat f)$ does, at a strain equal to $\hat f$ (the drive force is defined that
    way). At the largest drives its peak is higher and at a higher frequency than the linearized one: as in the
    hysteresis loops, the saturation of $m$ makes the element less soft and less lossy than its linearization. (The
    peak is read off the frequency grid, so it is only as fine as that grid.)
    '''),
]


# ============================================================================ 04 calibration
NB04 = [
    md(r'''
    # 4. Calibration on the shipped dataset (paper Fig. 4: $\alpha(p)$)

    **What this shows.** A Bayesian calibration (numpyro NUTS, started from an optax MAP fit) of the closed-form STZ
    model to the shipped dataset: posterior summary and convergence diagnostics, the data with posterior predictive
    bands, the STZ rate **$\alpha(p)$ with its 94 % HDI (Fig. 4)**, the posterior of the global parameters, and
    which parameters the data identify. The last section shows how to bring your own measured curves.

    The shipped data are **reconstructed, not measured** (the paper prints no data): the paper's model at its
    parameters plus noise. A calibration should therefore give back those parameters, which is checked below.
    All of it is `stzjax.calibration.run_calibration`; this notebook only displays its results.
    '''),
    code(SETUP),
    code('''
    import tempfile
    import warnings

    import arviz as az
    import stzjax.data
    from stzjax.calibration import fit_map, run_calibration
    from stzjax.params import reconstructed_alpha

    warnings.filterwarnings("ignore", category=FutureWarning)
    settings = (dict(num_warmup=60, num_samples=60, num_chains=2, n_restarts=2, n_curve_draws=30) if FAST
                else dict(num_warmup=1000, num_samples=1000, num_chains=4, n_restarts=32, n_curve_draws=200))
    out_dir = Path(tempfile.mkdtemp(prefix="stzjax_calibration_"))
    print(settings)
    '''),
    code('''
    res = run_calibration(None, model="closed", out_dir=out_dir, alpha_law="power", seed=0, progress_bar=False,
                          verbose=False, **settings)
    print(res.diagnostics.text())
    print("timings (s):", {k: round(v, 1) for k, v in res.timings.items()})
    '''),
    md('''
    ## Posterior summary

    Means, sds and 94 % HDIs (arviz), with R-hat and effective sample sizes. The last column is the value that made
    the synthetic data (the paper's parameters and the reconstruction's $\\alpha(p)$ law).
    '''),
    code(r'''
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
    '''),
    md('''
    ## Data and posterior predictive bands

    Dark band: 94 % of the posterior mean curve; light band: 94 % predictive (mean plus noise). Figures written by
    `run_calibration` (`out_dir`).
    '''),
    code('''
    for key in ("softening", "compaction"):
        if key in res.files:
            display(Image(filename=str(res.files[key]), width=900))
    '''),
    md(r'''
    ## Fig. 4: $\alpha(p)$ with its 94 % HDI

    The grey lines are the drive frequency $\omega(p) = \pi v_0/L$ of each wave and $3\omega$: where $\alpha \gg \omega$
    the softening no longer depends on $\alpha$ ($\mu/\mu_0 \to 1/(1+\kappa)$ as $\omega/\alpha\to 0$), so the data can
    only bound $\alpha$ from below there.
    '''),
    code('''
    display(Image(filename=str(res.files["alpha_of_p"]), width=600))
    '''),
    md('''
    ## Posterior of the global parameters
    '''),
    code('''
    globals_ = ["chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM"]
    axes = az.plot_posterior(res.idata, var_names=globals_, hdi_prob=0.94, ref_val={k: [{"ref_val": truth[k]}] for k in globals_},
                             figsize=(14, 6.5), textsize=10)
    show(np.ravel(axes)[0].figure)
    display(Image(filename=str(res.files["pairs"]), width=700))
    '''),
    md('''
    ## Identifiability

    Posterior sd over prior sd per parameter (`res.identifiability`): below 0.1 the data pin the parameter down, above
    0.5 the posterior is mostly the prior.
    '''),
    code('''
    ident = pd.DataFrame(res.identifiability)[["parameter", "prior_sd", "posterior_sd", "ratio", "verdict"]]
    display(fmt(ident))
    post = res.idata.posterior
    draws = np.column_stack([post[k].values.reshape(-1) for k in globals_])
    print("posterior correlation of the global parameters:")
    display(pd.DataFrame(np.corrcoef(draws.T), index=globals_, columns=globals_).round(2))
    '''),
    md(r'''
    **What the data identify, and what not.**

    - Every parameter's posterior is far narrower than its prior here (ratio well below 0.1): six pressures, two
      waves and the compaction curves together pin all of them down. That is what synthetic data made by the same
      model with small noise allow; measured data (model error, fewer pressures, no compaction) will be harder.
    - They are not determined independently. The correlations above (and the pair plot) show $\chi_0$ strongly
      anti-correlated with $\chi_1^S$ (the softening depends on $\chi(\hat f) = \chi_0 + \chi_1\tanh(\cdot)$ through
      $e^{-1/\chi}$, so a larger $\chi_0$ with a smaller $\chi_1$ keeps the high-drive softening), with $p_0$ (which
      sets the drive at which $\chi$ rises: $(p_0/p)^{1/6}\hat f$ in Eq. 10) and with $\epsilon_M$ (the compaction
      scales as $\Lambda^2\epsilon_M$ with $\Lambda = 2e^{-1/\chi}$). In this run $\chi_0$, $\chi_1^S$ and $\chi_1^P$ miss
      their marginal 94 % HDIs by about two sd each, all along that correlation (one shift along the long axis of the
      posterior, which one noise realization can produce); simulation-based calibration (`benchmarks/sbc.py`) is the
      check that the intervals have the right coverage on average.
    - $\epsilon_M$ enters only the compaction, which the shipped data have at one pressure only.
    - $\alpha(p)$ is identified where it is comparable to the drive frequency (here $\alpha/\omega_S$ runs from about
      0.4 to 6). Where $\alpha \gg \omega$ the softening becomes independent of $\alpha$ ($\mu/\mu_0 \to 1/(1+\kappa)$) and
      the data give only a lower bound: the library then marks it "bounded below only", and the power law
      ($\alpha_{\rm ref}$, $n$) carries the information across pressures. `alpha_law="free"` shows each pressure on
      its own.
    - The "bring your own curves" example below shows the other extreme: with shear softening only, $\chi_1^P$ and
      $\epsilon_M$ stay where the prior puts them: the data say nothing about them.
    - The paper fitted by hand and reports no uncertainties; these intervals are for the reconstruction's noise
      (0.2 % on the softening, $2\times10^{-6}$ on $\Delta V/V$), not for the real experiment.
    '''),
    md(r'''
    ## Bring your own measured curves

    A dataset is a folder of CSV files plus `metadata.json` (format: `data/README.md`). Columns carry their units:
    pressure in MPa, wave speed in m/s, modulus change and volume change as **fractions** (not percent), drive as the
    normalized $\hat f$. Below, a folder is written from plain text; as a stand-in for your measurements it holds a
    subset of the shipped reconstruction (S waves at two pressures), and its metadata says so.
    '''),
    code(r'''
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
    '''),
    md('''
    The loader validates everything and lists every problem it finds with file, column and row. Here the softening
    column was typed in percent and one pressure does not match a row of `conditions.csv`:
    '''),
    code(r'''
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
    '''),
    md('''
    A valid folder calibrates like the shipped one: `run_calibration(path, out_dir=...)` in Python or
    `stzjax calibrate path --out results/mine` on the command line. A quick MAP fit (free $\\alpha$ per pressure)
    of the example folder:
    '''),
    code('''
    m = fit_map(mine, model="closed", alpha_law="free", n_restarts=4 if FAST else 16, seed=0)
    print(m.table())
    '''),
    md(r'''
    This folder has shear softening only: no P-wave curves and no compaction. The fit therefore leaves $\chi_1^P$ and
    $\epsilon_M$ at the mode of their priors (0.015 and $10^7$): the data carry no information on them, and a NUTS run
    on this folder would return their priors. Add the curves that constrain a parameter before reading its value.
    '''),
    md(r'''
    ## The nonlinear model (the element's table)

    `model="nonlinear"` replaces the closed form by the periodic steady state of the nonlinear STZ element (Eqs. 4-5),
    read from its Chebyshev table (`stzjax.element_table`, error $\le 2\times10^{-5}$ against direct diffrax solves;
    direct solves at every NUTS step would take days). After sampling, `run_calibration` re-solves every data point
    directly at the posterior median and reports the largest difference.

    The shipped data were made by the **closed form**, which at the largest drives softens much more than the
    nonlinear element (P waves at 0.071 MPa, $\hat f = 10^{-4}$: about $-30\,\%$ against $-2.5\,\%$). The nonlinear
    model cannot follow those points, so its posterior is pulled off the values that made the data: a model
    mismatch that the MAP log densities make plain, not a sampler failure (the tests recover the truth with the
    nonlinear model on data made by the element).
    '''),
    code('''
    res_nl = run_calibration(None, model="nonlinear", out_dir=out_dir / "nonlinear", alpha_law="power", seed=0,
                             progress_bar=False, verbose=False, figures=False, **settings)
    print(res_nl.diagnostics.text())
    print("timings (s):", {k: round(v, 1) for k, v in res_nl.timings.items()})
    chk = res_nl.element_check
    print(f"table vs direct element solves at the posterior median ({chk['n_points']} points): "
          f"max |d softening| {chk['max_abs_softening']:.2e} ({chk['max_softening_in_sd']:.4f} noise sd), "
          f"max |d compaction| {chk['max_abs_compaction']:.2e}")
    print(f"MAP log density: closed form {res.map.log_density:.1f}, nonlinear element {res_nl.map.log_density:.1f}")
    '''),
    code(r'''
    rows = []
    for name in ("chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM", "log10_alpha_ref", "alpha_n"):
        c, n = res.nuts.samples[name].reshape(-1), res_nl.nuts.samples[name].reshape(-1)
        rows.append({"parameter": name, "value that made the data": truth[name], "closed form: mean": c.mean(),
                     "closed form: sd": c.std(), "nonlinear: mean": n.mean(), "nonlinear: sd": n.std()})
    display(fmt(pd.DataFrame(rows).set_index("parameter"), default="{:.4g}"))
    '''),
]


# ============================================================================ 05 speed vs accuracy
NB05 = [
    md(r'''
    # 5. Speed vs accuracy: work-precision and the fidelity map

    **What this shows.** (i) Work-precision: error against wall time for the ways of computing the steady-state
    observables (closed form, diffrax solvers at several tolerances), per regime, and the fastest method reaching
    $10^{-6}$. (ii) The fidelity map: where in (drive $\hat f$, pressure $p$) the closed form (paper Eqs. 7-11) is
    within the data's noise of the nonlinear element, and the rule `stzjax.fidelity.choose_model` that picks the
    cheapest adequate model. Both are loaded from the committed benchmark outputs in `benchmarks/results/` (JSON)
    when present; where a benchmark has not been run this notebook recomputes a small version through the library.
    No paper figure corresponds; this is the basis for the model choices of the other notebooks.
    '''),
    code(SETUP),
    code('''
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
    '''),
    md(r'''
    ## Work-precision

    From `benchmarks/results/work_precision.json` (written by `benchmarks/work_precision.py`, see its docstring for
    the exact task) when it exists: for the stress-driven S element at $p = 0.141$ MPa, in regimes of
    $\alpha/\omega$ and drive $\hat f$, the relative error of ($\mu/\mu_0$, $\hat m$) over one steady period against
    the wall time, for diffrax solvers and their scipy peers over a range of tolerances. Otherwise a small
    recomputation here: `stzjax.solve.steady_state` (nonlinear element, shooting, end to end) with two diffrax
    solvers at several tolerances (traced, so one compile per solver) against a tight Dopri8 reference, plus the
    closed form (whose error is the linearization error, not a tolerance).
    '''),
    code(r'''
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
    '''),
    code(r'''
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
    '''),
    md(r'''
    **Fastest method reaching a relative error of $10^{-6}$**, per problem (from the benchmark's summary when present):
    '''),
    code(r'''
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
    '''),
    md(r'''
    ## Fidelity map: where is the closed form good enough?

    From `benchmarks/results/fidelity.json` (written by `benchmarks/fidelity_map.py`): the measured error of the
    closed form against the nonlinear element over $\hat f \in [10^{-7}, 10^{-4}]$ and $p \in [0.05, 3]$ MPa at the
    reconstruction's $\alpha(p)$, for the softening and the compaction, with the noise level of the shipped data as
    a contour (solid) and the rule's boundary `needs_nonlinear` (dashed). Left of the dashed line the closed form is
    used. (The same maps as PNG: `benchmarks/results/fidelity_map_S.png`, `_P.png`.)
    '''),
    code(r'''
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
    '''),
    md(r'''
    The error of the closed form collapses onto $G(\alpha/\omega)\,\kappa\,\hat x^2$ (softening) and
    $G_m(\alpha/\omega)\,\hat x^2$ (relative $\hat m$) for $\hat x = \Omega\hat s/\chi \le 1$; the table above holds
    $G$ at the map's nodes. A live check of that promise at a few random points (the bound must be above the measured
    error wherever it is finite):
    '''),
    code(r'''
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
    '''),
]


# ============================================================================ 06 gradients
NB06 = [
    md(r'''
    # 6. Gradients: automatic differentiation vs finite differences, and what each costs

    **What this shows.** `jax.grad` through (i) the closed form (paper Eqs. 7-11: softening and compaction) and
    (ii) the nonlinear ODE element (Eqs. 4-5, periodic steady state by shooting in diffrax: $\mu/\mu_0$ and $\hat m$),
    with respect to the calibrated parameters $(\chi_0, \chi_1, \log_{10} p_0, \log_{10}\epsilon_M, \log_{10}\alpha)$,
    checked against central finite differences in a table; then the cost of one gradient by reverse mode
    (`jax.jacrev`, diffrax's default `RecursiveCheckpointAdjoint`), forward mode (`jax.jacfwd` with
    `adjoint=diffrax.ForwardMode()`) and finite differences, timed after compilation. These gradients are what
    the MAP fit and NUTS use. No paper figure corresponds.
    '''),
    code(SETUP),
    code('''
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
    '''),
    md(r'''
    ## (i) Closed form: softening and compaction

    At $p = 0.141$ MPa and $\hat f = 10^{-5}$ for both waves. Finite differences with relative step $10^{-5}$
    (truncation error ~$10^{-10}$ relative, round-off ~$10^{-11}$).
    '''),
    code(r'''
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
    '''),
    md(r'''
    ## (ii) Nonlinear ODE element: $\mu/\mu_0$ and $\hat m$ of the periodic steady state

    S wave, $p = 0.141$ MPa, $\hat f = 2\times10^{-5}$ ($\hat x \approx 0.9$: well into the nonlinear range).
    `steady_state` differentiates the shooting solution by the implicit-function theorem (see `stzjax.solve`).
    The solves run at rtol $10^{-10}$, so finite differences use a larger step ($10^{-4}$ relative) to stay above the
    solver's noise: expect agreement to ~$10^{-5}$ - $10^{-6}$, limited by the finite differences. $\epsilon_M$
    does not enter these two observables (exact zero).
    '''),
    code(r'''
    wave_ss, p_ss, f_ss = "S", 0.141e6, jnp.asarray(2e-5)
    th_ss = theta0(wave_ss, p_ss)


    def ss_obs(theta, adjoint=None):
        prm, cond = unpack(theta, wave_ss, p_ss)
        ss = steady_state(prm, cond, f_ss, model="nonlinear", drive="stress", adjoint=adjoint)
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
    '''),
    md('''
    ## Cost of one gradient

    Time for the full Jacobian of ($\\mu/\\mu_0$, $\\hat m$) with respect to the five parameters, best of 3 after the
    compile call, against one value solve. Finite differences need $2 \\times 5 = 10$ solves.
    '''),
    code(r'''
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
    '''),
    md(r'''
    Reverse and forward mode agree to round-off; with five parameters and two outputs both cost a small multiple
    of one solve, and forward mode is the natural choice when parameters are few (the shooting's implicit-function
    gradient makes either mode cheap: no differentiation through Newton iterations). Finite differences cost
    $2n$ solves and are only as accurate as the solver tolerance allows.
    '''),
]


NOTEBOOKS = {
    "01_softening.ipynb": NB01,
    "02_compaction.ipynb": NB02,
    "03_hysteresis_resonance.ipynb": NB03,
    "04_calibration.ipynb": NB04,
    "05_speed_accuracy.ipynb": NB05,
    "06_gradients.ipynb": NB06,
}


def make_notebook(cells) -> nbformat.NotebookNode:
    nb = new_notebook(cells=[nbformat.from_dict(dict(c)) for c in cells])
    nb.metadata["kernelspec"] = {"name": KERNEL, "display_name": "Python 3 (stzjax)", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def execute(nb, fast: bool, timeout: int = CELL_TIMEOUT_S):
    """Run nb in a fresh kernel with cwd notebooks/ (STZJAX_FAST=1 if fast, else unset)."""
    from nbclient import NotebookClient

    env = dict(os.environ)
    env.pop("STZJAX_FAST", None)
    if fast:
        env["STZJAX_FAST"] = "1"
    client = NotebookClient(nb, kernel_name=KERNEL, timeout=timeout, resources={"metadata": {"path": str(HERE)}})
    client.execute(env=env)
    return nb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--execute", action="store_true", help="run each notebook (full mode) and store its outputs")
    ap.add_argument("--fast", action="store_true", help="with --execute: STZJAX_FAST=1 (quick look; do not commit)")
    ap.add_argument("--only", nargs="*", default=None, help="prefixes of notebooks to build (e.g. 01 04)")
    ap.add_argument("--refresh-markdown", action="store_true",
                    help="keep the executed notebook's outputs and only replace its markdown cells (refused if any "
                         "code cell differs from its definition here: then re-execute)")
    args = ap.parse_args(argv)
    for name, cells in NOTEBOOKS.items():
        if args.only and not any(name.startswith(o) for o in args.only):
            continue
        nb = make_notebook(cells)
        if args.refresh_markdown:
            old = nbformat.read(HERE / name, as_version=4)
            same = len(old.cells) == len(nb.cells) and all(
                a.cell_type == b.cell_type and (a.cell_type == "markdown" or a.source == b.source)
                for a, b in zip(old.cells, nb.cells))
            if not same:
                print(f"{name}: code cells changed; re-execute it (--execute --only {name[:2]})", flush=True)
                return 1
            for a, b in zip(old.cells, nb.cells):
                if a.cell_type == "markdown":
                    a.source = b.source
            nb = old
        if args.execute:
            t = time.perf_counter()
            execute(nb, fast=args.fast)
            print(f"{name}: executed in {time.perf_counter() - t:.1f} s", flush=True)
        nbformat.validate(nb)
        nbformat.write(nb, HERE / name)
        print(f"wrote {HERE / name}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
