"""ModelSpec: everything static about one calibration problem (data, forward model, priors, alpha law), the
numpyro model bound to it (`spec.model`), and what can be read off its trace."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import numpyro

from ..choices import check_choice
from ..forward import Forward, make_forward
from ..chi_dynamics import ChiLaw
from .adapter import (data_conditions, f_scale_of, held_predictions, point_predictions, qinv_baseline,
                      series_predictions, stz_params_from)
from .model import stz_model
from .points import CalibrationData
from .priors import ALPHA_LAWS, GLOBAL_SITES, Priors
from .sweep_likelihood import SweepData, sweep_model


@dataclass(frozen=True, eq=False)
class ModelSpec:
    """Everything static about one calibration problem; `spec.model` is the numpyro model.

    sweeps: the raw resonance sweeps (calibration.sweep_likelihood.SweepData) for the sweep likelihood, which then
    replaces the points' likelihood (data: the sweeps' extracted dataset, whose conditions and points the priors,
    the packing bound and the report use); None: the points' likelihood. rate_spread: with a compaction time
    series, the chi law's spread of time scales over regions is sampled (model.chi_law); False: one time scale."""

    data: CalibrationData
    forward: Forward
    priors: Priors = Priors()
    alpha_law: str = "power"
    sweeps: SweepData | None = None
    rate_spread: bool = True

    def __post_init__(self):
        check_choice("alpha law", self.alpha_law, ALPHA_LAWS)
        if self.sweeps is not None and self.forward.model != "closed":
            raise ValueError(f"the sweep likelihood models every resonance with the closed-form modulus at each swept "
                             f"frequency; model {self.forward.model!r} is not available with it: use model 'closed', "
                             "or likelihood 'extracted'")
        if self.sweeps is not None and self.data.n_series:
            raise ValueError("the sweep likelihood does not take a compaction time series: use likelihood "
                             "'extracted'")
        if self.data.n_held and (self.sweeps is not None or self.data.storage_softening or self.data.resonance_softening
                                 or np.any(np.asarray(self.data.dataset.conditions.f_ref) > 0)
                                 or self.data.f_hat_scale_sd > 0):
            raise ValueError("conditions.csv hold_s (steady points measured at the end of a hold) is modelled for the "
                             "plain observables only: softening mu(f)/mu(f -> 0) - 1 at the drive frequency and dV/V "
                             "(metadata softening_observable 'modulus', no f_hat_ref, an exact f_hat, likelihood "
                             "'extracted'); remove the hold_s column to fit the points as steady")
        if self.data.f_hat_scale_sd > 0 and self.data.n_series:
            raise ValueError("a drive known up to a factor (metadata f_hat_scale_sd_dex) is not supported with a "
                             "compaction time series (compaction_time.csv): give its f_hat exactly")
        if self.alpha_law == "power" and self.data.n_pressures < 2:
            raise ValueError(
                f"alpha_law='power' needs softening at >= 2 pressures to estimate the exponent n; this dataset has "
                f"{self.data.n_pressures} ({self.data.pressures / 1e6} MPa). Use alpha_law='free' (one alpha per pressure)."
            )

    @property
    def likelihood(self) -> str:
        """"sweeps" (every resonance curve) or "extracted" (the points)."""
        return "extracted" if self.sweeps is None else "sweeps"

    @property
    def fit_sigma_amplitude(self) -> bool:
        return self.sweeps is not None and not self.sweeps.has_sigma

    @property
    def fit_sigma_soft(self) -> bool:
        return self.sweeps is None and bool(np.any(~np.isfinite(self.data.sigma_soft)))

    @property
    def fit_sigma_comp(self) -> bool:
        return self.sweeps is None and self.data.n_comp > 0 and bool(np.any(~np.isfinite(self.data.sigma_comp)))

    @property
    def fit_sigma_diss(self) -> bool:
        return self.sweeps is None and self.data.n_diss > 0 and bool(np.any(~np.isfinite(self.data.sigma_diss)))

    @property
    def fit_sigma_series(self) -> bool:
        return self.data.n_series > 0 and bool(np.any(~np.isfinite(self.data.sigma_series)))

    def model(self, y_soft=None, y_comp=None, y_series=None, y_diss=None):
        if self.sweeps is not None:  # its data are static arrays of SweepData: the keywords are not used
            sweep_model(self)
            return
        stz_model(self, y_soft=y_soft, y_comp=y_comp, y_series=y_series, y_diss=y_diss)

    def start_values(self) -> dict:
        """Sites whose MAP restarts all start at a given value (site -> value), not at prior draws: the sweep
        likelihood's modulus offsets start at 0, the measured reference peaks (calibration.sweep_likelihood)."""
        if self.sweeps is None:
            return {}
        start = {"modulus0_offset_z": np.zeros(len(self.data.cond_p))}
        if self.sweeps.absolute:
            start["f_hat_offset_z"] = np.zeros(self.sweeps.n_sweeps)
        return start

    def closed(self) -> "ModelSpec":
        """The same problem with the closed-form forward model (self if it is one already): prior draws and the
        (un)constraining transforms do not depend on the forward model, and the closed form traces in
        milliseconds where an ODE model compiles for seconds."""
        if self.forward.model == "closed":
            return self
        return ModelSpec(self.data, make_forward("closed", drive=self.forward.drive), self.priors, self.alpha_law,
                         self.sweeps, self.rate_spread)

    @property
    def observed(self) -> dict:
        """The observed values as model keyword arguments (none for the sweep likelihood: SweepData holds them)."""
        if self.sweeps is not None:
            return {}
        kw = {"y_soft": jnp.asarray(self.data.y_soft)}
        if self.data.n_comp:
            kw["y_comp"] = jnp.asarray(self.data.y_comp)
        if self.data.n_series:
            kw["y_series"] = jnp.asarray(self.data.y_series)
        if self.data.n_diss:
            kw["y_diss"] = jnp.asarray(self.data.y_diss)
        return kw


def model_trace(spec: ModelSpec) -> dict:
    """numpyro trace of the model, taken under abstract tracing (jax.make_jaxpr): no op is executed, so
    this costs milliseconds rather than the seconds of an eager (op-by-op, compile-per-primitive) run.
    Site values in the returned trace are tracers: use only names, types, shapes."""
    box = {}

    def traced():
        tr = numpyro.handlers.trace(numpyro.handlers.seed(spec.model, 0)).get_trace(**spec.observed)
        box["trace"] = {k: {"type": v["type"], "is_observed": v.get("is_observed", False),
                            "shape": jnp.shape(v["value"])} for k, v in tr.items()}
        return 0.0

    jax.make_jaxpr(traced)()
    return box["trace"]


def latent_sites(spec: ModelSpec) -> list[str]:
    """Names of the sampled (latent) sites, in model order."""
    return [k for k, s in model_trace(spec).items() if s["type"] == "sample" and not s["is_observed"]]


def parameter_sites(spec: ModelSpec) -> list[str]:
    """The latent sites and the deterministic parameters derived from them (log10_alpha of the free law), in
    model order; not the solver-failure count n_failed."""
    return [k for k, s in model_trace(spec).items()
            if (s["type"] == "sample" and not s["is_observed"]) or (s["type"] == "deterministic" and k != "n_failed")]


def packing_log_weights(spec: ModelSpec, draws: dict) -> np.ndarray:
    """The log weight (<= 0) of the prior's packing bound (model.packing_bound) at every draw of the box priors
    (site -> (n, ...), e.g. numpyro Predictive's prior draws): (n,) numpy, 0 when the bound is off. A box-prior draw
    kept with probability exp(weight) is a draw of the narrowed prior (`narrowed_prior_mask`)."""
    return np.asarray(_packing_weights_fn(spec)({k: jnp.asarray(v) for k, v in draws.items()}))


@functools.lru_cache(maxsize=8)
def _packing_weights_fn(spec: ModelSpec):
    """The jitted, vmapped weight of packing_log_weights, one per spec (prior_draws and the SBC call it once per
    round of rejection: one compilation, not one a round)."""
    kw = {k: None for k in ("y_soft", "y_comp", "y_series", "y_diss")}

    def one(v):
        model = numpyro.handlers.substitute(numpyro.handlers.seed(spec.model, 0), v)
        site = numpyro.handlers.trace(model).get_trace(**kw).get("packing_bound")
        return jnp.zeros(()) if site is None else site["fn"].log_factor

    return jax.jit(jax.vmap(one))


def narrowed_prior_mask(spec: ModelSpec, draws: dict, seed: int = 0) -> np.ndarray:
    """(n,) bool: which box-prior draws to keep so that the kept ones follow the narrowed prior (rejection with
    acceptance probability exp(packing weight))."""
    w = packing_log_weights(spec, draws)
    return np.random.default_rng(seed).uniform(size=w.shape) < np.exp(w)


def predict_points(spec: ModelSpec, values: dict, cond_idx, f, forward: Forward | None = None,
                   family: str | None = None):
    """adapter.PointPredictions (softening, compaction, Q^-1 with the baseline where values hold log10_Qinv0, ok)
    at arbitrary (condition row, f) points for one parameter set.

    forward defaults to spec.forward; an 'auto' forward's mask must then match the points. family: what the points
    are, "soft", "comp" or "diss" (all of one family), or None: the data's own points in data order. Where the
    data's Q^-1 is a resonance width (metadata q_inverse_observable), the dissipation points' Q^-1 is computed as
    one (adapter.point_predictions' width_at)."""
    params = stz_params_from(values)
    scale = f_scale_of(values)
    cond = data_conditions(spec.data, params, values["log10_alpha"], scale)
    qinv0 = qinv_baseline(spec.data, values["log10_Qinv0"]) if "log10_Qinv0" in values else None
    width_at = None
    if spec.data.width_q_inverse:
        if family is None and len(np.asarray(f)) != len(spec.data.f):
            raise ValueError(f"predict_points: {len(np.asarray(f))} points are not the data's {len(spec.data.f)}: say "
                             "which family they are (family='soft', 'comp' or 'diss')")
        width_at = spec.data.family_slice("diss") if family is None else (slice(None) if family == "diss" else None)
    pred = point_predictions(forward or spec.forward, params, cond, jnp.asarray(f) * scale, group=np.asarray(cond_idx),
                             qinv0=qinv0, f_ref=spec.data.softening_reference(scale), storage=spec.data.storage_softening,
                             width_at=width_at, resonance=spec.data.resonance_softening)
    if spec.data.n_held and family is None:  # the data's own points: those measured after a hold, at its end
        pred = held_predictions(pred, params, cond, chi_law_of(values), spec.data)
    return pred


def chi_law_of(values: dict) -> ChiLaw:
    """The chi law of a set of site values (log10_tau_chi; log10_rate_spread where sampled, else 0)."""
    return ChiLaw(log10_tau_chi=values["log10_tau_chi"], log10_rate_spread=values.get("log10_rate_spread", 0.0))


def predict_series(spec: ModelSpec, values: dict, data: CalibrationData | None = None):
    """(dV_rel, ok) at the compaction time-series rows of `data` (default spec.data; e.g. a dense time grid from
    CalibrationData.with_series) for one parameter set (values must hold log10_tau_chi; log10_rate_spread where
    the spec samples it, else 0)."""
    data = spec.data if data is None else data
    params = stz_params_from(values)
    cond = data_conditions(data, params, values["log10_alpha"])
    return series_predictions(params, cond, chi_law_of(values), data)


def sampled_names(spec: ModelSpec) -> list[str]:
    """Posterior variables of the summary: the globals, noise sds, alpha-law and per-pressure alpha."""
    names = list(GLOBAL_SITES)
    if spec.alpha_law == "power":
        names += ["log10_alpha_ref", "alpha_n"]
    names.append("log10_alpha")
    if spec.fit_sigma_soft:
        names.append("sigma_soft")
    if spec.fit_sigma_comp:
        names.append("sigma_comp")
    if spec.data.has_chi_law:
        names.append("log10_tau_chi")
        if spec.rate_spread:
            names.append("log10_rate_spread")
    if spec.fit_sigma_series:
        names.append("sigma_series")
    if spec.data.n_diss:
        names.append("log10_Qinv0")
    if spec.data.f_hat_scale_sd > 0:
        names.append("log10_f_hat_scale")
    if spec.fit_sigma_diss:
        names.append("sigma_diss")
    if spec.sweeps is not None:
        names.append("ln_modulus0_offset")
        if spec.sweeps.rising_loss:
            names.append("qinv_rise")
    if spec.fit_sigma_amplitude:
        names.append("sigma_amplitude")
    return names


__all__ = ["ModelSpec", "chi_law_of", "latent_sites", "model_trace", "narrowed_prior_mask", "packing_log_weights", "parameter_sites",
           "predict_points", "predict_series", "sampled_names"]
