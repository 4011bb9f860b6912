"""From raw resonance sweeps to a calibration dataset: fit every sweep, write softening and dissipation.

    stzjax extract SWEEPS --out DATASET        (extract_dataset)

Per sweep (one (wave, p, drive_level); stzjax.data.sweeps) two line shapes (LINE_SHAPES) are fitted by weighted least squares
(Levenberg-Marquardt in log parameters, all sweeps at once, jit + vmap):

    resonator   stzjax.resonator.constant_modulus_amplitude: the single-mode resonator whose modulus is constant
                along the sweep; its peak frequency f_r gives mu' ~ f_r^2, its Q^-1 the loss tangent -Im/Re mu*
    lorentzian  stzjax.resonator.lorentzian_amplitude, the usual baseline: f_r and the half-power width f_r Q^-1

The resonator line shape is the one written out; the Lorentzian's values sit beside it in extraction.csv so that the
difference (the Lorentzian's bias, growing with Q^-1) is visible. Uncertainties: the covariance (J^T W J)^-1 at the
optimum, scaled by the reduced chi-square where the file gives no sigma.

Per condition (wave, p) the reference is its lowest drive level:
- softening.csv: dmod_rel = (f_r / f_r,ref)^2 - 1 at the other levels; conditions.csv records the reference's drive
  as f_hat_ref, so the calibration compares mu(f)/mu(f_ref) - 1, not the softening from f -> 0;
- dissipation.csv: Q^-1 at every level;
- sigma: propagated from the fits and from f_hat's own error (effective variance: the slope between neighbouring
  levels times sd f_hat, with its correlation to the fitted f_r or Q^-1). The reference's error is shared by every
  softening point of a condition; the calibration treats the points as independent, which slightly understates it;
- conditions.csv: v0 = 2 L f_r,ref (the fundamental, wavelength 2 L) and f_drive_Hz = f_r,ref;
- f_hat from the sweep folder's drive_mapping ("strain": pi u_peak / L, u_peak the fitted peak displacement;
  "constant": c * drive_level, with "sd_dex" the calibration fits the factor: metadata f_hat_scale_sd_dex).

What a resonance measures is written into the metadata, and the calibration models it (the sweeps' own
declarations, where their metadata make them, win):
- "v0_state": "reference": v0 is the reference state's speed, whose storage modulus lies below the model's
  unrelaxed modulus0 by a few per cent (modulus0 is solved from rho v0^2 = Re mu*(f_ref),
  calibration.adapter.reference_modulus0);
- "softening_observable": "resonance_frequency": the softening is (f_r(f) / f_r,ref)^2 - 1, each level at its own
  resonance; the calibration evaluates every point at the model's own resonance (calibration.adapter.
  resonance_predictions). At one fixed frequency this would be the storage modulus Re mu* ("storage"), where Eq. 8's
  softening is the travelling wave's 1 / Re(1/mu*) = |mu*|^2 / Re mu*: they differ by 1 + tan^2 delta;
- "q_inverse_observable": "half_power_width": a fitted peak's Q^-1 is its width over its frequency, and the
  calibration computes the width of the model's own resonance (stzjax.forward.resonance_q_inverse).
stzjax.synthetic.generate_sweeps holds the modulus fixed at the reference resonance across its sweeps, so its
metadata say "storage" and "tan_delta", which are exact for them.
Before the two were modelled, a calibration of extracted synthetic sweeps was off by ~0.01 dex in alpha and 2-4 % in
chi1 (3-15 sd); tests/test_extract.py checks the recovery with them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .choices import check_choice
from .data.containers import Dataset
from .data.read import (COMPACTION_FILE, CONDITION_COLUMNS, CONDITION_OPTIONAL, CONDITIONS_FILE, DISSIPATION_FILE,
                        FAMILIES, METADATA_FILE, SERIES_FILE, SOFTENING_FILE, Table, assemble)
from .data.sweeps import RESONANCE_FILE, Sweeps, load_sweeps, sweep_problems
from .data.text import fmt_float, mpa_text
from .data.write import write_dataset
from .files import staged_folder, write_text_atomic
from .resonator import constant_modulus_amplitude, lorentzian_amplitude

__all__ = ["LINE_SHAPES", "SweepFits", "extract_dataset", "fit_sweeps", "plot_sweep", "sweeps_to_dataset"]

LINE_SHAPES = {"resonator": constant_modulus_amplitude, "lorentzian": lorentzian_amplitude}
LM_ITERATIONS = 60
#: The amplitude sd assumed where the file gives no sigma (the fit's covariance is then rescaled by its chi-square).
DEFAULT_REL_SD = 0.01


@dataclasses.dataclass(frozen=True)
class SweepFits:
    """Fits of n_sweeps sweeps with one line shape (LINE_SHAPES); arrays (n_sweeps,).

    f_r (Hz), q_inverse, peak (the amplitude unit) with one-sd errors sd_f_r, sd_q_inverse, sd_peak; chi2_red: the
    reduced chi-square (with the file's sigma; ~1 for a model that fits); n: points per sweep; converged: the
    last accepted Levenberg-Marquardt step, or the Gauss-Newton step from the result, is below 1e-8 in every log
    parameter. cov_log: (n_sweeps, 3, 3) the covariance of
    (log f_r, log Q^-1, log peak)."""

    line_shape: str
    f_r: np.ndarray
    q_inverse: np.ndarray
    peak: np.ndarray
    sd_f_r: np.ndarray
    sd_q_inverse: np.ndarray
    sd_peak: np.ndarray
    chi2_red: np.ndarray
    n: np.ndarray
    converged: np.ndarray
    cov_log: np.ndarray


def _padded(sw: Sweeps):
    """(f, a, s, w) of shape (n_sweeps, n_max): frequency, amplitude, sd (the file's, else DEFAULT_REL_SD of the
    amplitude, rescaled later) and weight 1 on data, 0 on padding."""
    n_max = max(len(sw.sweep_rows(j)) for j in range(sw.n_sweeps))
    f = np.ones((sw.n_sweeps, n_max))
    a = np.ones_like(f)
    s = np.ones_like(f)
    w = np.zeros_like(f)
    for j in range(sw.n_sweeps):
        r = sw.sweep_rows(j)
        f[j, :len(r)], a[j, :len(r)], w[j, :len(r)] = sw.f_hz[r], sw.amplitude[r], 1.0
        s[j, :len(r)] = np.where(np.isfinite(sw.sigma[r]), sw.sigma[r], DEFAULT_REL_SD * sw.amplitude[r])
        f[j, len(r):] = sw.f_hz[r][-1]
    return f, a, s, w


def _start(f, a, w):
    """Log parameters from the samples: the highest point, and the half-power width of the points above
    max / sqrt 2 (at least the grid spacing)."""
    i = np.argmax(np.where(w > 0, a, -np.inf))
    above = (a >= a[i] / np.sqrt(2)) & (w > 0)
    width = max(f[above].max() - f[above].min(), np.min(np.diff(f[w > 0])))
    return np.log([f[i], width / f[i], a[i]])


@jax.jit
def _lm_fit(x0, f, a, s, w, model_index):
    def model(x, ff):
        fr, q, pk = jnp.exp(x[0]), jnp.exp(x[1]), jnp.exp(x[2])
        return jax.lax.switch(model_index, [lambda: constant_modulus_amplitude(ff, fr, q, pk),
                                            lambda: lorentzian_amplitude(ff, fr, q, pk)])

    def residual(x, ff, aa, ss, ww):
        return ww * (model(x, ff) - aa) / ss

    def one(x0, ff, aa, ss, ww):
        def step(_, carry):
            x, lam, last = carry
            r = residual(x, ff, aa, ss, ww)
            J = jax.jacfwd(residual)(x, ff, aa, ss, ww)
            A, g = J.T @ J, J.T @ r
            dx = -jnp.linalg.solve(A + lam * jnp.diag(jnp.diag(A) + 1e-12), g)
            better = jnp.sum(residual(x + dx, ff, aa, ss, ww) ** 2) < jnp.sum(r**2)
            return (jnp.where(better, x + dx, x), jnp.where(better, lam / 3, lam * 4),
                    jnp.where(better, jnp.max(jnp.abs(dx)), last))

        x, _, last = jax.lax.fori_loop(0, LM_ITERATIONS, step, (x0, 1e-3, jnp.inf))
        r = residual(x, ff, aa, ss, ww)
        J = jax.jacfwd(residual)(x, ff, aa, ss, ww)
        cov = jnp.linalg.inv(J.T @ J)
        # the undamped Gauss-Newton step from the result: at the optimum it is ~0 even where the last accepted step
        # was not (the steps after it rejected, rounding keeping the sum of squares from falling further)
        gn = jnp.max(jnp.abs(cov @ (J.T @ r)))
        return x, cov, jnp.sum(r**2), jnp.minimum(last, gn)

    return jax.vmap(one)(x0, f, a, s, w)


def fit_sweeps(sw: Sweeps, line_shape: str = "resonator") -> SweepFits:
    """Fit every sweep of `sw` with one of LINE_SHAPES, the peak's line shape (module docstring; a word apart from
    the STZ forward models of stzjax.choices: the two-step route does not depend on them)."""
    check_choice("line shape", line_shape, tuple(LINE_SHAPES))
    f, a, s, w = _padded(sw)
    x0 = np.stack([_start(f[j], a[j], w[j]) for j in range(sw.n_sweeps)])
    x, cov, chi2, last = (np.asarray(v) for v in _lm_fit(jnp.asarray(x0), jnp.asarray(f), jnp.asarray(a),
                                                        jnp.asarray(s), jnp.asarray(w), list(LINE_SHAPES).index(line_shape)))
    n = w.sum(1).astype(int)
    chi2_red = chi2 / (n - 3)
    have_sigma = np.array([np.all(np.isfinite(sw.sigma[sw.sweep_rows(j)])) for j in range(sw.n_sweeps)])
    scale = np.where(have_sigma, 1.0, chi2_red)
    cov = cov * scale[:, None, None]
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))  # of the log parameters
    vals = np.exp(x)
    return SweepFits(line_shape, vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 0] * sd[:, 0], vals[:, 1] * sd[:, 1],
                     vals[:, 2] * sd[:, 2], np.where(have_sigma, chi2_red, np.nan), n, last < 1e-8, cov)


def f_hat_of(sw: Sweeps, fits: SweepFits) -> np.ndarray:
    """(n_sweeps,) the model's drive f_hat of every sweep, by the folder's drive_mapping."""
    m = sw.drive_mapping
    if m["kind"] == "strain":
        return np.pi * fits.peak / sw.L
    levels = np.array([sw.sweep_key(j)[2] for j in range(sw.n_sweeps)])
    return float(m["f_hat_per_drive_level"]) * levels


def sweeps_to_dataset(sw: Sweeps, fits: SweepFits) -> tuple[Dataset, list[dict]]:
    """The calibration Dataset (softening, dissipation, conditions) of fitted sweeps, and one row per sweep for
    extraction.csv. Raises ValueError if a condition has one drive level only (no softening without a reference)."""
    f_hat = f_hat_of(sw, fits)
    keys = [sw.sweep_key(j) for j in range(sw.n_sweeps)]
    conds = list(dict.fromkeys((wv, p) for wv, p, _ in keys))
    cond_rows, soft_rows, diss_rows, table = [], [], [], []
    sd_f_hat = f_hat * fits.sd_peak / fits.peak if sw.drive_mapping["kind"] == "strain" else np.zeros_like(f_hat)
    for wave, p in conds:
        js = sorted((j for j, k in enumerate(keys) if k[:2] == (wave, p)), key=lambda j: keys[j][2])
        if len(js) < 2:
            raise ValueError(f"condition (wave {wave}, p {p / 1e6:g} MPa) has one drive level: a softening needs a "
                             "reference sweep at a lower drive")
        ref = js[0]
        fr0, sd0 = fits.f_r[ref], fits.sd_f_r[ref]
        cond_rows.append((len(cond_rows) + 1, {"wave": wave, "p_MPa": mpa_text(p),
                                               "v0_m_per_s": fmt_float(2.0 * sw.L * fr0),
                                               "f_drive_Hz": fmt_float(fr0), "f_hat_ref": fmt_float(f_hat[ref])}))
        ratio = fits.f_r[js] / fr0
        dmod = ratio**2 - 1.0
        sd_dmod = 2 * ratio * np.hypot(fits.sd_f_r[js] / fr0, ratio * sd0 / fr0)
        # errors in f_hat (the fitted peak's) move a point along its curve: the effective variance adds
        # (slope sd_f_hat)^2, the slope from the neighbouring levels
        fj = f_hat[js]
        slope = lambda y: np.gradient(y, fj) if len(js) > 2 else np.full(len(js), (y[1] - y[0]) / (fj[1] - fj[0]))  # noqa: E731
        # var(y - slope df) = var y + slope^2 var f - 2 slope cov(y, f): the peak's error, which sets f_hat's, is
        # correlated with f_r's and (strongly, negatively: peak Q^-1 ~ F / k^2 mu') with Q^-1's
        strain = sw.drive_mapping["kind"] == "strain"
        cov_fr_f = fits.cov_log[js, 0, 2] * fits.f_r[js] * f_hat[js] if strain else 0.0
        cov_q_f = fits.cov_log[js, 1, 2] * fits.q_inverse[js] * f_hat[js] if strain else 0.0
        s_d, s_q = slope(dmod), slope(fits.q_inverse[js])
        var_f = sd_f_hat[js] ** 2
        sd_dmod = np.sqrt(sd_dmod**2 + s_d**2 * var_f - 2 * s_d * (2 * fits.f_r[js] / fr0**2) * cov_fr_f)
        sd_q = np.sqrt(fits.sd_q_inverse[js] ** 2 + s_q**2 * var_f - 2 * s_q * cov_q_f)
        for i, j in enumerate(js):
            cells = {"wave": wave, "p_MPa": mpa_text(p), "f_hat": fmt_float(f_hat[j])}
            diss_rows.append((len(diss_rows) + 1, {**cells, "Qinv": fmt_float(fits.q_inverse[j]),
                                                   "sigma": fmt_float(sd_q[i])}))
            if j != ref:
                soft_rows.append((len(soft_rows) + 1, {**cells, "dmod_rel": fmt_float(dmod[i]),
                                                       "sigma": fmt_float(sd_dmod[i])}))
            table.append({"wave": wave, "p_MPa": p / 1e6, "drive_level": keys[j][2], "f_hat": f_hat[j],
                          "sd_f_hat": sd_f_hat[j], "reference": j == ref, "sweep": j})
    meta = json.loads(json.dumps(sw.metadata))
    meta["extracted_from"] = {"sweeps": str(sw.path), "line_shape": fits.line_shape, "reference": "lowest drive level of "
                              "each condition", "sweeps_generator": meta.pop("generator", None)}
    meta["generator"] = None
    # what these numbers are: ratios of resonance frequencies, the reference state's speed, and peak widths, unless
    # the sweeps' metadata say otherwise (generate_sweeps' resonances hold the modulus fixed at the reference
    # resonance: their frequencies give the storage modulus there, their widths tan delta)
    meta.setdefault("softening_observable", "resonance_frequency")
    meta["v0_state"] = "reference"
    meta.setdefault("q_inverse_observable", "half_power_width")
    meta.setdefault("drive_amplitude", "strain")  # f_hat is the peak strain (or stands for it up to the mapping's constant)
    if sw.drive_mapping["kind"] == "constant" and sw.drive_mapping.get("sd_dex", 0.0) > 0:
        meta["f_hat_scale_sd_dex"] = float(sw.drive_mapping["sd_dex"])  # the constant is then a parameter
    meta["provenance"] = (f"Extracted by stzjax.extract from the resonance sweeps in {sw.path} ({fits.line_shape} peak "
                          f"model). The sweeps' provenance: {sw.metadata['provenance']}")
    tables = {"conditions": Table(CONDITIONS_FILE, list(CONDITION_COLUMNS + CONDITION_OPTIONAL), cond_rows),
              "softening": Table(SOFTENING_FILE, ["wave", "p_MPa", "f_hat", "dmod_rel", "sigma"], soft_rows),
              "dissipation": Table(DISSIPATION_FILE, ["wave", "p_MPa", "f_hat", FAMILIES["dissipation"][1], "sigma"],
                                   diss_rows)}
    files = {"conditions": CONDITIONS_FILE, "softening": SOFTENING_FILE, "compaction": COMPACTION_FILE,
             "compaction_time": SERIES_FILE, "dissipation": DISSIPATION_FILE, "metadata": METADATA_FILE}
    return assemble(None, meta, tables, files), table


def plot_sweep(sw: Sweeps, j: int, fits: dict, path: Path) -> Path:
    """One sweep: data with error bars, both fitted peaks, and their standardized residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = sw.sweep_rows(j)
    f, a, s = sw.f_hz[r], sw.amplitude[r], sw.sigma[r]
    wave, p, level = sw.sweep_key(j)
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(6.4, 5.4), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    ax.errorbar(f, a, yerr=np.where(np.isfinite(s), s, np.nan), fmt="o", ms=3, color="k", elinewidth=0.6,
                label="data")
    fine = np.linspace(f.min(), f.max(), 400)
    for (name, fit), col in zip(fits.items(), ("C0", "C3")):
        args = (fit.f_r[j], fit.q_inverse[j], fit.peak[j])
        ax.plot(fine, np.asarray(LINE_SHAPES[name](fine, *args)), color=col, lw=1.3,
                label=f"{name}: f_r = {fit.f_r[j]:.2f} Hz, Q^-1 = {fit.q_inverse[j]:.4g}")
        sd = np.where(np.isfinite(s), s, DEFAULT_REL_SD * a)
        axr.plot(f, (a - np.asarray(LINE_SHAPES[name](f, *args))) / sd, "o-", ms=2.5, lw=0.7, color=col)
    ax.set_ylabel(f"amplitude ({sw.amplitude_unit})")
    ax.set_title(f"resonance sweep: {wave} waves, {p / 1e6:.4g} MPa, drive level {level:.4g}", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    axr.axhline(0, color="k", lw=0.6)
    axr.set_ylabel("residual / sd (-)")
    axr.set_xlabel("drive frequency (Hz)")
    axr.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def extract_dataset(sweeps, out, figures: bool = True) -> dict:
    """Load a sweep folder (or take a Sweeps), fit it, and write the dataset folder `out` (conditions.csv,
    softening.csv, dissipation.csv, metadata.json) with extraction.csv (every sweep's fits with both peak models)
    and, with figures, figures/sweep_NNN.png. Written into a staging folder and moved in whole (an interrupted run
    leaves no half dataset). Returns {"dataset": Dataset, "fits": {model: SweepFits}, "rows": [...]}."""
    if isinstance(sweeps, Sweeps):  # made in memory: the checks load_sweeps makes on a file
        sw = sweeps
        sweep_problems(sw, "sweeps" if sw.path is None else Path(sw.path) / RESONANCE_FILE).raise_if_any()
    else:
        sw = load_sweeps(sweeps)
    fits = {name: fit_sweeps(sw, name) for name in LINE_SHAPES}
    ds, rows = sweeps_to_dataset(sw, fits["resonator"])
    header = ["sweep", "wave", "p_MPa", "drive_level", "f_hat", "reference"] + [
        f"{m}_{k}" for m in LINE_SHAPES for k in ("f_r_Hz", "sd_f_r_Hz", "Qinv", "sd_Qinv", "peak", "chi2_red",
                                                  "converged")]
    lines = [",".join(header)]
    for row in rows:
        j = row["sweep"]
        cells = [str(j), row["wave"], fmt_float(row["p_MPa"]), fmt_float(row["drive_level"]), fmt_float(row["f_hat"]),
                 str(bool(row["reference"])).lower()]
        for m, fit in fits.items():
            cells += [fmt_float(fit.f_r[j]), fmt_float(fit.sd_f_r[j]), fmt_float(fit.q_inverse[j]),
                      fmt_float(fit.sd_q_inverse[j]), fmt_float(fit.peak[j]),
                      "" if not math.isfinite(fit.chi2_red[j]) else fmt_float(fit.chi2_red[j]),
                      str(bool(fit.converged[j])).lower()]
        lines.append(",".join(cells))
    with staged_folder(out) as tmp:
        write_dataset(tmp, ds)
        write_text_atomic(Path(tmp) / "extraction.csv", "\n".join(lines) + "\n")
        if figures:
            (Path(tmp) / "figures").mkdir()
            for j in range(sw.n_sweeps):
                plot_sweep(sw, j, fits, Path(tmp) / "figures" / f"sweep_{j:03d}.png")
    return {"dataset": ds, "fits": fits, "rows": rows}
