"""The sweep likelihood (`--likelihood sweeps`): every resonance curve as recorded, amplitude against frequency.

The two-step route (`--likelihood extracted`, stzjax.extract) fits each peak with a line shape whose modulus is
constant along the sweep and calibrates the extracted softening and Q^-1. This likelihood instead models each
sweep j (condition row c, drive f_hat_j) at each of its swept angular frequencies w_i:

    a_ji = g_j h_j(w_i) + noise,   h_j(w) = k^2 modulus0_c / |k^2 mu_tot(w) - rho w^2|,   k = pi / L,
    mu_tot(w) = mu*(w; chi(f_hat_j)) - i Q0^-1_c Re mu*(w; chi(f_hat_j)),

the single-mode resonator with the closed-form STZ modulus at every swept frequency (dispersive, MODEL.md section
5), chi set by the sweep's drive, a non-STZ loss Q0^-1 per condition inside the modulus (never one per sweep: a
free loss per sweep would absorb the drive dependence that identifies alpha), and a gain g_j per sweep (the
transducer's, and the drive force, which the data do not give apart from it).

* The gain is integrated out, flat in log g (p(g) ~ 1/g: a scale has no preferred unit): with A = sum h^2/s^2,
  B = sum a h/s^2 and g* = B/A, the sweep's marginal likelihood is, by Laplace's method (exact up to
  O(sd(g)/g)^2 ~ 1e-5 at 1 % noise),
      log L_j = -sum log s - 1/2 sum ((a - g* h)/s)^2 + 1/2 log A - log B  (+ constants).
  It is unchanged by h -> c h, so the drive force, which sets the scale of h, need not be modelled.
* modulus0_c: the unrelaxed modulus of every condition is free. It starts from the reference convention of the
  extracted dataset (v0 = 2 L f_r of the condition's lowest-drive sweep, stzjax.extract) and is sampled as
  ln(modulus0_c / modulus0_ref_c) = s_c z_c, s_c the reference peak's fitted relative modulus sd (2 sd(f_r)/f_r),
  with the prior ln ratio ~ Normal(0, Priors.modulus0_offset_scale): 1 % in modulus (0.5 % in frequency), 5-50
  times what a resonance resolves, so the data decide it. The MAP starts every restart at z = 0, the measured
  peak (ModelSpec.start_values): prior draws of it would place model peaks off the swept windows.
* f_hat_j: with the drive mapping "strain" the drive is the sweep's peak strain, which its fitted peak amplitude
  measures to ~0.1-0.5 %; that error moves chi, and at the precision of a resonance frequency (1e-5) it matters:
  taken as exact it put log10 p0 5 sd off on the shipped design. So f_hat_j is a parameter, with the measurement
  f_fit_j ~ Normal(f_hat_j, its fitted sd) as its likelihood (sweep_drives). With "constant" it is c * drive_level
  (times the common factor where metadata give its sd).
* a rising loss (optional: CalibrationConfig.rising_loss, `--rising-loss`): a non-STZ loss that grows with the
  drive, e.g. frictional, beside the baseline: Q0^-1_c + q_rise f_hat_j / f_max inside the modulus, f_max the largest
  fitted peak strain, q_rise ~ HalfNormal(Priors.qinv_rise_scale) (site "qinv_rise": the rise at the strongest drive;
  c = q_rise / f_max >= 0). One for the dataset, not one per condition: a free rise per condition would take up the
  drive dependence of the STZ loss that identifies alpha there.
* noise: the file's sigma where given; otherwise relative, s = sigma_amplitude |a| with sigma_amplitude ~
  HalfNormal(Priors.sigma_amplitude_scale) (the observed amplitude stands in for the mean, so that the gain stays
  linear: at 1 % noise each point's s is off by ~1 % at random).
* every other prior is the extracted route's (calibration.model), the packing bound included, evaluated at the
  extracted dataset's points, so the two routes share one prior.

Only the closed form is available here (ModelSpec checks it): the nonlinear element's first-harmonic modulus at
every swept frequency is not tabulated. A non-finite curve (h) is a rejected proposal, counted in n_failed.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .. import closed_form as cf
from ..params import Condition, take_rows
from .adapter import data_conditions, qinv_baseline
from .model import alpha_per_pressure, drive_scale, global_parameters, packing_bound, qinv_baselines
from .points import CalibrationData
from .priors import Priors

#: the floor of the relative modulus sd s_c that scales the offsets' coordinate
MIN_OFFSET_SCALE = 1e-7


@dataclass(frozen=True, eq=False)
class SweepData:
    """The sweeps as static arrays, padded to n_max frequencies.

    cond_idx (n_sweeps,): the sweep's condition row of the CalibrationData; f_hat (n_sweeps,): its drive by the
    folder's drive_mapping (stzjax.extract.f_hat_of: for "strain" the fitted peak strain pi u_peak / L, f_hat_sd its
    relative sd from the fit; for "constant" c * drive_level, f_hat_sd 0); absolute: the drive is the sweep's
    measured peak strain (mapping "strain"), known to f_hat_sd; omega, amplitude, sigma, weight (n_sweeps, n_max): angular frequency (rad/s), amplitude (the file's unit), its sd (NaN: not given) and 1
    on data, 0 on padding. offset_scale (k,): s_c of every condition row. labels: "S 0.071 MPa level 2.3e-06" per
    sweep; amplitude_unit: the file's. rising_loss: the model has a non-STZ loss rising with drive (module docstring).
    """

    cond_idx: np.ndarray
    f_hat: np.ndarray
    f_hat_sd: np.ndarray
    absolute: bool
    omega: np.ndarray
    amplitude: np.ndarray
    sigma: np.ndarray
    weight: np.ndarray
    offset_scale: np.ndarray
    labels: tuple
    amplitude_unit: str
    rising_loss: bool = False

    @property
    def n_sweeps(self) -> int:
        return int(self.cond_idx.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.weight.sum())

    @property
    def f_max(self) -> float:
        """The largest fitted peak strain (or nominal drive): the rising loss's unit of drive."""
        return float(np.max(self.f_hat))

    @property
    def has_sigma(self) -> bool:
        return bool(np.all(np.isfinite(self.sigma[self.weight > 0])))


def sweep_data(sweeps, data: CalibrationData, rising_loss: bool = False) -> SweepData:
    """SweepData of a stzjax.data.Sweeps against the CalibrationData of its extracted dataset (stzjax.extract:
    the same sweeps' conditions, in the same (wave, p) order), with or without the rising loss. ValueError names a
    sweep whose condition is missing."""
    from ..extract import f_hat_of, fit_sweeps

    fits = fit_sweeps(sweeps)
    f_hat = f_hat_of(sweeps, fits)
    n_max = max(len(sweeps.sweep_rows(j)) for j in range(sweeps.n_sweeps))
    shape = (sweeps.n_sweeps, n_max)
    omega, amp, sig, w = np.ones(shape), np.zeros(shape), np.ones(shape), np.zeros(shape)
    cond_idx, labels = [], []
    scale = np.full(len(data.cond_p), np.inf)
    for j in range(sweeps.n_sweeps):
        wave, p, level = sweeps.sweep_key(j)
        rows = np.nonzero((data.cond_wave == wave) & np.isclose(data.cond_p, p, rtol=1e-9, atol=0.0))[0]
        if rows.size != 1:
            raise ValueError(f"sweep ({wave}, {p / 1e6:g} MPa, drive_level {level:g}) has no condition row in the "
                             "extracted dataset")
        c = int(rows[0])
        cond_idx.append(c)
        labels.append(f"{wave} {p / 1e6:.4g} MPa level {level:.3g}")
        i = sweeps.sweep_rows(j)
        n = len(i)
        omega[j, :n] = 2.0 * np.pi * sweeps.f_hz[i]
        omega[j, n:] = omega[j, n - 1]
        amp[j, :n], sig[j, :n], w[j, :n] = sweeps.amplitude[i], sweeps.sigma[i], 1.0
        # the condition's reference is its lowest drive (stzjax.extract): sweeps come sorted by drive_level
        if not np.isfinite(scale[c]):
            rel = 2.0 * fits.sd_f_r[j] / fits.f_r[j]  # NaN for noise-free sweeps (no sd to fit)
            scale[c] = rel if np.isfinite(rel) and rel > MIN_OFFSET_SCALE else MIN_OFFSET_SCALE
    missing = [f"{data.cond_wave[r]} {data.cond_p[r] / 1e6:g} MPa" for r in np.nonzero(~np.isfinite(scale))[0]]
    if missing:
        raise ValueError(f"conditions without a sweep: {', '.join(missing)}")
    absolute = sweeps.drive_mapping["kind"] == "strain"
    rel = fits.sd_peak / fits.peak
    f_hat_sd = (np.where(np.isfinite(rel) & (rel > MIN_OFFSET_SCALE), rel, MIN_OFFSET_SCALE) if absolute
                else np.zeros(sweeps.n_sweeps))
    return SweepData(np.asarray(cond_idx), np.asarray(f_hat, float), f_hat_sd, absolute, omega, amp, sig, w, scale,
                     tuple(labels), sweeps.amplitude_unit, bool(rising_loss))


def curve_conditions(cond: Condition, sd: SweepData, omega) -> Condition:
    """The Condition of every sweep's condition row at angular frequencies omega (n_sweeps, m)."""
    rows = take_rows(cond, jnp.asarray(sd.cond_idx))
    rows = jax.tree_util.tree_map(lambda x: x[:, None] if jnp.ndim(x) else x, rows)
    return eqx.tree_at(lambda c: c.omega, rows, jnp.asarray(omega))


def resonance_shapes(params, cond: Condition, qinv0, sd: SweepData, f_hat, omega=None, qinv_rise=0.0):
    """h (n_sweeps, m): k^2 modulus0 / |k^2 mu_tot(w) - rho w^2| of every sweep at angular frequencies omega
    (default: its swept ones, sd.omega; module docstring; dimensionless, the response to a unit force up to the
    gain). cond: (k,) conditions (their modulus0 the sampled one); qinv0: (k,) the baselines Q0^-1; f_hat
    (n_sweeps,): every sweep's drive; qinv_rise: the rising loss's rise at sd.f_max (0: none)."""
    c = curve_conditions(cond, sd, sd.omega if omega is None else omega)
    f_hat = jnp.asarray(f_hat)
    mu = cf.complex_modulus(params, c, f_hat[:, None])
    loss = jnp.asarray(qinv0)[jnp.asarray(sd.cond_idx)] + qinv_rise * f_hat / sd.f_max
    mu_tot = mu - 1j * loss[:, None] * jnp.real(mu)
    k2 = (jnp.pi / c.L) ** 2
    return k2 * c.modulus0 / jnp.abs(k2 * mu_tot - c.rho * c.omega**2)


def best_gains(h, a, s, w):
    """g* (n_sweeps,): the weighted least-squares gain of every sweep (B / A of the module docstring)."""
    iv = w / s**2
    return jnp.sum(iv * a * h, -1) / jnp.sum(iv * h**2, -1)


def gain_marginal_log_likelihood(h, a, s, w):
    """(n_sweeps,) log likelihood of every sweep with its gain integrated out, flat in log g (module docstring);
    h, a, s, w: (n_sweeps, n_max) model shape, amplitude, sd and weight (0 on padding)."""
    iv = w / s**2
    A = jnp.sum(iv * h**2, -1)
    B = jnp.sum(iv * a * h, -1)
    g = B / A
    chi2 = jnp.sum(iv * (a - g[:, None] * h) ** 2, -1)
    n = jnp.sum(w, -1)
    return (-jnp.sum(w * jnp.log(s), -1) - 0.5 * chi2 + 0.5 * jnp.log(A) - jnp.log(B)
            - 0.5 * (n - 1.0) * jnp.log(2.0 * jnp.pi))


def amplitude_sd(sd: SweepData, sigma_rel=None):
    """(n_sweeps, n_max) the amplitude sd: the file's sigma, else sigma_rel |a| (1 on padding)."""
    a = np.where(sd.weight > 0, np.abs(sd.amplitude), 1.0)
    if sd.has_sigma:
        return jnp.asarray(np.where(sd.weight > 0, sd.sigma, 1.0))
    return jnp.where(jnp.asarray(sd.weight) > 0, sigma_rel * jnp.asarray(a), 1.0)


def modulus_offsets(priors: Priors, sd: SweepData, cond: Condition) -> Condition:
    """cond with every row's modulus0 scaled by exp(s_c z_c), z_c ~ Normal(0, modulus0_offset_scale / s_c) (site
    "modulus0_offset_z"; the ln ratio is the deterministic site "ln_modulus0_offset")."""
    s = jnp.asarray(sd.offset_scale)
    with numpyro.plate("sweep_condition", s.shape[0]):
        z = numpyro.sample("modulus0_offset_z", dist.Normal(0.0, priors.modulus0_offset_scale / s))
    return with_modulus0_offsets(cond, numpyro.deterministic("ln_modulus0_offset", s * z))


def with_modulus0_offsets(cond: Condition, ln_ratio) -> Condition:
    """cond with every row's modulus0 times exp(ln_ratio) (k,)."""
    return eqx.tree_at(lambda c: c.modulus0, cond, cond.modulus0 * jnp.exp(ln_ratio))


def sweep_drives(sd: SweepData, f_scale):
    """(n_sweeps,) every sweep's drive f_hat. Mapping "strain" (sd.absolute): f_hat_j = f_fit_j exp(r_j z_j),
    z_j ~ Normal(0, 1) (site "f_hat_offset_z"), f_fit_j the fitted peak strain and r_j its relative sd (sd.f_hat,
    sd.f_hat_sd): the measurement of the peak as the likelihood of the true f_hat_j, flat in ln f_hat_j (the gain
    that the sweep's likelihood integrates out takes the amplitude's level, which is what f_fit measures, so the two
    do not count it twice). Otherwise the nominal f_hat times the drive's common factor f_scale."""
    if not sd.absolute:
        return jnp.asarray(sd.f_hat) * f_scale
    with numpyro.plate("sweep", sd.n_sweeps):
        z = numpyro.sample("f_hat_offset_z", dist.Normal(0.0, 1.0))
    return jnp.asarray(sd.f_hat) * jnp.exp(jnp.asarray(sd.f_hat_sd) * z)


def sweep_log_likelihood(params, cond, qinv0, sd: SweepData, f_hat, s, qinv_rise=0.0):
    """(log likelihood (n_sweeps,), ok (n_sweeps,)): the gain-marginal likelihood of every sweep (module
    docstring); ok False where its curve is not finite and positive."""
    h = resonance_shapes(params, cond, qinv0, sd, f_hat, qinv_rise=qinv_rise)
    ok = jnp.all(jnp.isfinite(h) & (h > 0), -1)
    ll = gain_marginal_log_likelihood(jnp.where(ok[:, None], h, 1.0), jnp.asarray(sd.amplitude), s,
                                      jnp.asarray(sd.weight))
    return ll, ok


def sweep_model(spec):
    """The numpyro model of the sweep likelihood (module docstring): the extracted route's priors, the modulus
    offsets and the gain-marginal likelihood of every sweep (one factor, "y_sweeps")."""
    data, priors, sd = spec.data, spec.priors, spec.sweeps
    params = global_parameters(priors)
    log10_alpha = alpha_per_pressure(priors, data, spec.alpha_law)
    scale = drive_scale(data)
    cond = data_conditions(data, params, log10_alpha, scale)
    if np.isfinite(priors.packing_bound):
        pts = take_rows(cond, jnp.asarray(data.cond_idx))
        packing_bound(priors, cf.compaction(params, pts, jnp.asarray(data.f) * scale, spec.forward.drive))
    qinv0 = qinv_baseline(data, qinv_baselines(priors, data))
    cond = modulus_offsets(priors, sd, cond)
    qinv_rise = numpyro.sample("qinv_rise", dist.HalfNormal(priors.qinv_rise_scale)) if sd.rising_loss else 0.0
    f_hat = sweep_drives(sd, scale)
    sigma_rel = None if sd.has_sigma else numpyro.sample("sigma_amplitude", dist.HalfNormal(
        priors.sigma_amplitude_scale))
    ll, ok = sweep_log_likelihood(params, cond, qinv0, sd, f_hat, amplitude_sd(sd, sigma_rel), qinv_rise)
    n_failed = numpyro.deterministic("n_failed", jnp.sum(~ok))
    numpyro.factor("solver_failure", jnp.where(n_failed > 0, -jnp.inf, 0.0))
    numpyro.factor("y_sweeps", jnp.sum(jnp.where(ok, ll, 0.0)))


def sweep_curves(spec, values: dict):
    """(mean amplitude (n_sweeps, n_max), sd (n_sweeps, n_max), gain (n_sweeps,)) at one set of site values: g* h,
    g* the gain that fits best (the mode of its conditional posterior)."""
    from .adapter import f_scale_of, stz_params_from

    data, sd = spec.data, spec.sweeps
    params = stz_params_from(values)
    scale = f_scale_of(values)
    cond = data_conditions(data, params, values["log10_alpha"], scale)
    cond = with_modulus0_offsets(cond, values["ln_modulus0_offset"])
    qinv0 = qinv_baseline(data, values["log10_Qinv0"])
    f_hat = jnp.asarray(sd.f_hat) * (jnp.exp(jnp.asarray(sd.f_hat_sd) * values["f_hat_offset_z"]) if sd.absolute
                                     else scale)
    h = resonance_shapes(params, cond, qinv0, sd, f_hat, qinv_rise=values.get("qinv_rise", 0.0))
    s = amplitude_sd(sd, values.get("sigma_amplitude"))
    g = best_gains(h, jnp.asarray(sd.amplitude), s, jnp.asarray(sd.weight))
    return g[:, None] * h, s, g


__all__ = ["SweepData", "amplitude_sd", "best_gains", "curve_conditions", "gain_marginal_log_likelihood",
           "modulus_offsets", "resonance_shapes", "sweep_curves", "sweep_data", "sweep_model",
           "with_modulus0_offsets"]
