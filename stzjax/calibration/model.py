"""The numpyro model of the calibration: priors, swappable forward model, likelihood (one short function a block).

The model is composed of short functions, one per block (numpyro-examples style):

    global_parameters  -> STZParams (chi0, chi1_S, chi1_P, log10 p0, log10 epsM)
    alpha_per_pressure -> log10 alpha at every pressure ("free" or hierarchical "power" law)
    forward model      -> (softening, compaction, Q^-1, ok) at every observed point, one batched call
    qinv_baselines     -> with dissipation data: the non-STZ loss Q0^-1 of every condition with dissipation points
    softening_likelihood / compaction_likelihood / dissipation_likelihood -> one Normal per observed point
    chi_law            -> with a compaction time series or held points: its rate log10_tau_chi and spread
                          log10_rate_spread; series_likelihood; held points predicted at the end of their hold

Priors (MODEL.md section 4 and the paper's Supplementary; every number is in `Priors`):

* chi0 ~ TruncatedNormal(0.1, 0.04) on [0.03, 0.2]. The Supplementary gives chi0 ~ O(0.1).
  chi0 enters through exp(-1/chi0): below 0.03 the STZ density Lambda = 2 exp(-1/chi) < 1e-14 and
  no softening could be seen at all; above 0.2, kappa(0) is O(100), i.e. the unperturbed modulus
  would already be reduced a hundredfold (a fluid, not a jammed pack). The bounds keep exp(-1/chi)
  finite and the gradients tame, which an unbounded prior does not.
* chi1_S, chi1_P ~ TruncatedNormal(0.015, 0.015) on [0, 0.1]: chi1 ~ O(0.01) (Supplementary);
  zero (no acoustic lubrication) is allowed; chi1 > 0.1 would more than double chi.
* log10(p0 / Pa) ~ Normal(31, 3). The drive enters as tanh[(p0/p)^(1/6) f / c_f]; the paper's
  critical drive f_crit ~ 1e-5 lies inside the measured drive range 1e-6..1e-4, i.e.
  (p0/p)^(1/6) in 1e4..1e6 and log10 p0 in ~ 29..41 at p ~ 0.1..2 MPa: +-3 covers that.
* log10 epsM ~ Normal(7, 1.5): compaction ~ Lambda^2 epsM with Lambda ~ 1e-7..1e-6 and a measured
  dV/V ~ 1e-6..1e-4 gives epsM ~ 1e5..1e9.
* "free" (one alpha per pressure, shared by S and P): sampled as the STZ lag z = w_ref / alpha, a real number
  with z ~ Normal(0, 5), alpha = w_ref / |z| (w_ref: geometric mean of the drive frequencies at that pressure;
  log10_alpha is recorded as a deterministic site). Why this parameterization: the closed form sees alpha only
  through r = alpha^2 / (alpha^2 + w^2) = 1 / (1 + (w/alpha)^2) (mu/mu0 = 1/(1 + kappa r)), the compaction
  through sqrt(r). Where alpha >> w the data only bound alpha from below, and in log alpha that bound is a
  super-exponential wall (1 - r ~ exp(-2 ln(alpha/w))) next to a flat, prior-dominated tail that NUTS diverges
  on (docs/calibration.md, "The sampled coordinates"). In z the likelihood is smooth through z = 0 (alpha ->
  infinity, r -> 1) and the geometry is near-Gaussian. The prior itself:
  |z| = w tau_STZ-like phase lag is half-normal with scale 5, i.e. alpha/w > 0.1 with 95 % probability (alpha ~
  0.1 w would already suppress the softening a hundredfold; 1/tau ~ 1e4 1/s for 0.7 mm glass beads at 0.1 MPa
  against w ~ 3e4 .. 1e5 rad/s) and an e^-ln(alpha/w) tail towards alpha >> w, where the data bound alpha
  from below only (the report says so). The sign of z is not identified: summaries use log10_alpha.
* "power": log10 alpha_i = log10 alpha_ref - n log10(p_i / p_ref) + tau eps_i, p_ref the geometric mean of the
  pressures (decorrelates alpha_ref and n), n ~ Normal(0.5, 0.5), eps_i ~ Normal(0, 1) (non-centred) and a FIXED
  scatter tau = 0.02 dex (Priors.alpha_scatter): the power law is a soft constraint that lets each alpha_i
  deviate from it by ~5 %. alpha_ref is sampled as the free law's alpha is, through the lag z_ref = w_ref /
  alpha_ref ~ Normal(0, 5) (Priors.alpha_lag_ref_loc, alpha_lag_ref_scale; w_ref: the geometric mean of the
  pressures' drive frequencies, CalibrationData.omega_law_ref), for the same reason: where alpha >> w the data
  bound alpha from below only, and in log10 alpha_ref (the earlier parameterization, with log10 alpha_ref ~
  Normal(4.5, 1)) that bound is a super-exponential wall. In z_ref every lag w_i / alpha_i is linear in z_ref
  and the likelihood is smooth through z_ref = 0 (alpha -> infinity). tau is not sampled: with six pressures
  and alpha_i known to 0.01-0.04 dex the data only say tau < ~0.03 dex, and a sampled tau -> 0 makes a funnel
  (centred or non-centred alike); a larger fixed tau leaves the bounded-below-only alphas a sharp lower data
  wall of their own (the measurements behind both: docs/calibration.md, "The sampled coordinates"). Set
  alpha_scatter larger for a looser law (expect some divergences), or use "free".
* log10(tau_chi / s) ~ Normal(3, 1.5), only with a compaction time series (compaction_time.csv): chi's linear
  relaxation time at the reference drive f_ref = 1e-5 (stzjax.chi_dynamics.ChiLaw, MODEL.md section 8), one
  for every condition; sampled in log space (it spans decades). The paper gives no number; Fig. 1(d)'s
  relaxation runs over ~1e2..1e4 s, and the prior's 95 % range 1 s .. 1e6 s covers any plausible lab rate.
  The series is always predicted by the closed-form averaged law, solved exactly per drive level
  (chi_dynamics.relaxed_chi), whatever the forward model of the steady curves. Also with conditions.csv hold_s:
  the steady points of those conditions are predicted at the end of their hold (adapter.held_predictions).
* log10_rate_spread ~ Uniform(0, 8) decades with log10_tau_chi (unless ModelSpec.rate_spread is False: 0): the
  width of the log-uniform spread of chi's time scales over the pack's regions (MODEL.md section 8b); 0 is the
  single-rate law, 8 is the widest the law takes (a series that asks for more is flagged in the report).
* Q0^-1 ~ HalfNormal(0.05) per condition with dissipation points, only with dissipation.csv: the measured
  internal friction is Q^-1 = Q0^-1 + Q_STZ^-1(f), the baseline the loss that is not STZ (radiation into the
  cell, viscous and frictional losses at the transducers, the electronics), constant in drive. Q0 >= 10 with 95 %
  probability (unconsolidated packs have Q ~ 10-100; a well-isolated cell far more, down to Q0^-1 -> 0, where the
  density is largest). The data pin it at the lowest drives. It is what makes the STZ loss identifiable from its
  rise with drive, not from its absolute level: Q_STZ^-1 rises with kappa(f) as w alpha / (alpha^2 + w^2) while
  the softening rises as alpha^2 / (alpha^2 + w^2), so their ratio pins alpha / w also where alpha >> w.
  Why half-normal, not log-normal: the data are linear in Q0^-1, and this prior is nearly flat over the range they
  measure (its density falls by 8 % from 0 to 0.02), so a pinned baseline is not pulled. The log-normal over
  decades that it replaces (log10 Q0^-1 ~ Normal(-2.5, 1)) falls as ~1/Q0^-1 over that range: it pulled every
  baseline down by a small share of its sd, and with a dozen baselines on one direction of the posterior (the STZ
  loss up, chi0 up, the baselines down) the pulls added up to about one posterior sd in chi0, so the 94 % HDIs of
  the materials with dissipation covered their truths less often than 94 % (docs/calibration.md, "Other
  materials"; benchmarks/map_coverage.py measured both priors).
  Sampled coordinate (the prior on Q0^-1 is the half-normal above; only the coordinate NUTS moves in differs):
  t with Q0^-1 = c softplus(t), c the condition's dissipation noise sd (the file's sigma, median over its points;
  Priors.sigma_diss_scale where the file gives none), `qinv0_scale`; log10_Qinv0 is a deterministic site.
  Why: where the STZ loss explains the measured loss at the lowest drives, the data bound Q0^-1 from above only,
  at about c, and in log10 Q0^-1 that bound is a super-exponential wall (the likelihood falls as exp(-(10^y/c)^2))
  beside a prior-dominated tail towards Q0 -> infinity: the posterior there was 2-3 times wider than the
  Laplace approximation at the MAP and skewed, NUTS needed ~45 leapfrog steps a draw and diverged at the wall. In t
  the bound is Gaussian (t ~ Q0^-1 / c near it), a well-pinned baseline (Q0^-1 >> c) is linear in t as the data
  are, and the tail towards Q0^-1 -> 0 is the prior's (t ~ ln(Q0^-1 / c)).
* log10_f_hat_scale ~ Normal(0, sd), only with metadata f_hat_scale_sd_dex = sd > 0: the files' f_hat are known up
  to a common factor (a per-setup drive calibration, e.g. sweeps with drive_mapping "constant" and its sd_dex); the
  model's drive is f_hat * 10**log10_f_hat_scale. The user states sd (the calibration's own uncertainty).
* The joint prior is narrowed by one physical criterion (the prior above, times packing_bound's weight): the
  compaction predicted at every point of the design, softening points included, stays within what a bead pack can
  compact or dilate, |dV/V| <= Priors.packing_bound = 1 - 0.55/0.64 = 0.14 (random loose to random close
  packing). Why: under the box priors above about half of the prior's draws predict |dV/V| > 0.14 on the shipped
  design (up to dV/V ~ 1e2, a pack a hundred times its volume), and with a file's sigma of 2e-6 such a draw pins
  the parameters to a valley of relative width 1e-8 (Hessian eigenvalues to 1e20) that no search or sampler
  resolves; no bead pack produces those data. The criterion couples chi0, epsM and alpha and removes none of the
  boxes' marginal ranges (chi0 to 0.19, q99 0.15, on the shipped design). It is a smooth wall (a Gaussian
  penalty in ln |dV/V| beyond the bound, PACKING_WALL_WIDTH), so that its weight exp(penalty) <= 1 is a rejection
  probability: benchmarks/sbc.py draws its truths from exactly this prior. packing_bound = inf switches it off.
* noise: the file's sigma where given; otherwise one sd per observable family,
  sigma_soft ~ HalfNormal(0.01) (a resonance-frequency resolution of ~0.1-0.5 % in modulus),
  sigma_comp ~ HalfNormal(1e-5) (sub-micrometre height resolution over an 18.5 mm pack),
  sigma_diss ~ HalfNormal(1e-3) (a 2-5 % resolution of the resonance width at Q^-1 ~ 0.01-0.03).

Forward models (stzjax.forward, vocabulary in stzjax.choices): "closed", "linear", "nonlinear" (the
nonlinear element, by default read from its Chebyshev table, stzjax.element_table; element="ode" solves
every point with diffrax at every evaluation) and "auto" (the element only where the fidelity rule says
the closed form is not good enough). The model sees them through calibration.adapter.

A failed solve (nonlinear element, result != 0; with the table: a point outside its domain) sets the log
density to -inf, so that NUTS rejects
the proposal; the number of failed points is recorded in the deterministic site `n_failed` (a scalar: the
mean predictions are not recorded inside the sampled model, posterior.posterior_predictions computes them after
sampling, vmapped and jitted once).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from ..chi_dynamics import ChiLaw
from ..params import STZParams
from .adapter import (data_conditions, held_predictions, point_predictions, qinv_baseline, series_predictions,
                      stz_params_from)
from .points import CalibrationData
from .priors import Priors


def global_parameters(priors: Priors) -> STZParams:
    """chi0, chi1_S, chi1_P, log10 p0, log10 epsM (eps0, epsZ, s0/p fixed at the paper's values)."""
    return stz_params_from({name: numpyro.sample(name, prior) for name, prior in priors.distributions().items()})


#: |z| is floored here (alpha / w_ref <= 1e6): beyond, r = 1 to 1e-12 and alpha**2 could overflow.
ALPHA_LAG_FLOOR = 1e-6


def alpha_per_pressure(priors: Priors, data: CalibrationData, alpha_law: str):
    """log10(alpha / s^-1) at every pressure, shape (n_p,): free (through the lag z = data.omega_ref / alpha,
    see the module docstring), or a power law + scatter around p_ref = data.p_ref."""
    n_p = data.n_pressures
    if alpha_law == "free":
        with numpyro.plate("pressure", n_p):
            z = numpyro.sample("alpha_lag", dist.Normal(0.0, priors.alpha_lag_scale))
        la = jnp.log10(jnp.asarray(data.omega_ref)) - jnp.log10(jnp.maximum(jnp.abs(z), ALPHA_LAG_FLOOR))
        return numpyro.deterministic("log10_alpha", la)
    pressures, p_ref = data.pressures, data.p_ref
    z_ref = numpyro.sample("alpha_lag_ref", dist.Normal(priors.alpha_lag_ref_loc, priors.alpha_lag_ref_scale))
    n = numpyro.sample("alpha_n", dist.Normal(priors.alpha_n_loc, priors.alpha_n_scale))
    a_ref = numpyro.deterministic("log10_alpha_ref", jnp.log10(data.omega_law_ref)
                                  - jnp.log10(jnp.maximum(jnp.abs(z_ref), ALPHA_LAG_FLOOR)))
    with numpyro.plate("pressure", n_p):
        eps = numpyro.sample("alpha_scatter_z", dist.Normal(0.0, 1.0))
    law = a_ref - n * jnp.log10(jnp.asarray(pressures) / p_ref)
    return numpyro.deterministic("log10_alpha", law + priors.alpha_scatter * eps)


#: The packing wall's width in ln |dV/V|: the penalty is -(ln(|dV/V| / bound) / width)^2 / 2 per point beyond the
#: bound (a factor 2 over it costs 3.8 nats, 4 costs 15). In log space because the compaction is a product
#: (Lambda^2 epsM m_hat^2): a wall linear in dV/V would be super-exponential in the sampled log10 epsM, a
#: wall that NUTS's trajectories diverge on.
PACKING_WALL_WIDTH = 0.25


def packing_bound(priors: Priors, compaction):
    """The physical narrowing of the prior (module docstring): a factor 'packing_bound' of
    -sum_i (ln(max(|dV/V_i|, b) / b) / PACKING_WALL_WIDTH)^2 / 2 over the predicted compaction (n,) at every point,
    b = priors.packing_bound; returns that log weight (<= 0)."""
    b = priors.packing_bound
    excess = jnp.log(jnp.maximum(jnp.abs(compaction), b) / b) / PACKING_WALL_WIDTH
    log_weight = -0.5 * jnp.sum(excess**2)
    numpyro.factor("packing_bound", log_weight)
    return log_weight


def noise_sd(name: str, file_sigma: np.ndarray, scale: float):
    """The file's sigma where given, else one HalfNormal(scale) sd for the whole family."""
    s = np.asarray(file_sigma, float)
    have = np.isfinite(s)
    if np.all(have):
        return jnp.asarray(s)
    fam = numpyro.sample(name, dist.HalfNormal(scale))
    return jnp.where(jnp.asarray(have), jnp.asarray(np.where(have, s, 1.0)), fam)


def softening_likelihood(mu, sigma, y):
    with numpyro.plate("soft_point", mu.shape[0]):
        numpyro.sample("y_soft", dist.Normal(mu, sigma), obs=y)


def compaction_likelihood(mu, sigma, y):
    with numpyro.plate("comp_point", mu.shape[0]):
        numpyro.sample("y_comp", dist.Normal(mu, sigma), obs=y)


def dissipation_likelihood(mu, sigma, y):
    with numpyro.plate("diss_point", mu.shape[0]):
        numpyro.sample("y_diss", dist.Normal(mu, sigma), obs=y)


def qinv0_scale(priors: Priors, data: CalibrationData) -> np.ndarray:
    """c (m,): the scale of the baselines' sampled coordinate (module docstring), per condition row with dissipation
    points (data.diss_rows): the median of the file's sigma over the condition's points, Priors.sigma_diss_scale
    where the file gives none."""
    cidx, sigma = data.family_cond_idx("diss"), np.asarray(data.sigma_diss, float)
    scale = []
    for r in data.diss_rows:
        s = sigma[cidx == r]
        s = s[np.isfinite(s) & (s > 0)]
        scale.append(float(np.median(s)) if s.size else float(priors.sigma_diss_scale))
    return np.asarray(scale)


def qinv0_coordinate(log10_qinv0, scale):
    """t with Q0^-1 = scale softplus(t), from log10 Q0^-1 (the inverse of the model's map; starts and truths)."""
    return dist.transforms.SoftplusTransform().inv(10.0 ** jnp.asarray(log10_qinv0) / jnp.asarray(scale))


def qinv_baselines(priors: Priors, data: CalibrationData, q0_prior: dist.Distribution | None = None):
    """log10 Q0^-1 of every condition row with dissipation points (data.diss_rows), shape (m,): the half-normal prior,
    sampled as t = softplus^-1(Q0^-1 / c) (site "qinv0_coordinate"; module docstring). q0_prior: another prior on
    Q0^-1 (a positive distribution) in the same coordinate, for studies of the prior (benchmarks/map_coverage.py)."""
    c = jnp.asarray(qinv0_scale(priors, data))
    ln10 = float(np.log(10.0))
    q0 = dist.HalfNormal(priors.qinv0_prior_scale) if q0_prior is None else q0_prior
    coordinate = dist.TransformedDistribution(q0, [dist.transforms.AffineTransform(0.0, 1.0 / c),
                                                   dist.transforms.SoftplusTransform().inv])
    with numpyro.plate("diss_condition", len(data.diss_rows)):
        t = numpyro.sample("qinv0_coordinate", coordinate)
    # log softplus(t) -> t below t = -30 (relative error < 1e-13); softplus itself would underflow to 0 at t ~ -745
    log_softplus = jnp.where(t < -30.0, t, jnp.log(jnp.logaddexp(jnp.maximum(t, -30.0), 0.0)))
    return numpyro.deterministic("log10_Qinv0", (jnp.log(c) + log_softplus) / ln10)


def series_likelihood(mu, sigma, y):
    with numpyro.plate("series_point", mu.shape[0]):
        numpyro.sample("y_series", dist.Normal(mu, sigma), obs=y)


def chi_law(priors: Priors, rate_spread: bool = True) -> ChiLaw:
    """The chi law's rate, tau_chi at f_ref (s), sampled in log space, and (rate_spread) the spread of time scales
    over the pack's regions, W decades ~ Uniform(0, rate_spread_max); else W = 0, one time scale (the other law
    settings: defaults)."""
    log10_tau = numpyro.sample("log10_tau_chi", dist.Normal(priors.log10_tau_chi_loc, priors.log10_tau_chi_scale))
    spread = numpyro.sample("log10_rate_spread", dist.Uniform(0.0, priors.rate_spread_max)) if rate_spread else 0.0
    return ChiLaw(log10_tau_chi=log10_tau, log10_rate_spread=spread)


def drive_scale(data: CalibrationData):
    """With metadata f_hat_scale_sd_dex > 0: the common factor the files' f_hat are known up to (a per-setup drive
    calibration), log10 ~ Normal(0, sd); else 1. In the closed form it is degenerate with p0 (chi depends on
    (p0/p)^(1/6) f only): compaction or the nonlinear element's m_hat are what separate the two."""
    if data.f_hat_scale_sd <= 0:
        return 1.0
    return 10.0 ** numpyro.sample("log10_f_hat_scale", dist.Normal(0.0, data.f_hat_scale_sd))


def stz_model(spec, y_soft=None, y_comp=None, y_series=None, y_diss=None):
    """Joint model of all softening curves (every pressure, S and P), the compaction curves, the dissipation
    curves and the compaction time series."""
    data, priors = spec.data, spec.priors
    params = global_parameters(priors)
    log10_alpha = alpha_per_pressure(priors, data, spec.alpha_law)
    scale = drive_scale(data)
    cond = data_conditions(data, params, log10_alpha, scale)
    qinv0 = qinv_baseline(data, qinv_baselines(priors, data)) if data.n_diss else None
    pred = point_predictions(spec.forward, params, cond, data.f * scale, group=data.cond_idx, qinv0=qinv0,
                             f_ref=data.softening_reference(scale), storage=data.storage_softening,
                             width_at=data.family_slice("diss") if data.width_q_inverse else None,
                             resonance=data.resonance_softening)
    law = chi_law(priors, spec.rate_spread) if data.has_chi_law else None
    pred = held_predictions(pred, params, cond, law, data)
    ok = pred.ok
    if data.n_series:
        series, ok_series = series_predictions(params, cond, law, data)
        ok = jnp.concatenate([ok, ok_series])
    n_failed = numpyro.deterministic("n_failed", jnp.sum(~ok))
    # A failed solve is a rejected proposal, not a data point.
    numpyro.factor("solver_failure", jnp.where(n_failed > 0, -jnp.inf, 0.0))
    if np.isfinite(priors.packing_bound):
        packing_bound(priors, pred.compaction)
    softening_likelihood(pred.softening[data.family_slice("soft")],
                         noise_sd("sigma_soft", data.sigma_soft, priors.sigma_soft_scale), y_soft)
    if data.n_comp:
        compaction_likelihood(pred.compaction[data.family_slice("comp")],
                              noise_sd("sigma_comp", data.sigma_comp, priors.sigma_comp_scale), y_comp)
    if data.n_diss:
        dissipation_likelihood(pred.q_inverse[data.family_slice("diss")],
                               noise_sd("sigma_diss", data.sigma_diss, priors.sigma_diss_scale), y_diss)
    if data.n_series:
        series_likelihood(jnp.where(ok_series, series, 0.0),
                          noise_sd("sigma_series", data.sigma_series, priors.sigma_series_scale), y_series)


__all__ = [
    "packing_bound", "qinv0_coordinate", "qinv0_scale", "qinv_baselines", "stz_model",
]
