"""Priors of the calibration, every number in one frozen dataclass, and the names of the global sites.

The justification of each prior is in stzjax.calibration.model's docstring (the numpyro model).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import numpyro.distributions as dist

ALPHA_LAWS = ("free", "power")
#: The global (pressure-independent) parameters, in the order tables and plots use.
GLOBAL_SITES = ("chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM")
#: Paper values (MODEL.md section 4) in the sampled parameterization.
PAPER_VALUES = {"chi0": 0.065, "chi1_S": 0.02, "chi1_P": 0.013, "log10_p0": float(np.log10(2.2e31)),
                "log10_epsM": float(np.log10(1.9e7))}
LABELS = {
    "chi0": r"$\chi_0$",
    "chi1_S": r"$\chi_{1,S}$",
    "chi1_P": r"$\chi_{1,P}$",
    "log10_p0": r"$\log_{10}(p_0/\mathrm{Pa})$",
    "log10_epsM": r"$\log_{10}\epsilon_M$",
    "log10_tau_chi": r"$\log_{10}(\tau_\chi/\mathrm{s})$",
    "log10_Qinv0": r"$\log_{10} Q_0^{-1}$",
}


#: The largest volume change a bead pack can show: from random loose (volume fraction ~0.55) to random close packing
#: (~0.64), |dV/V| <= 1 - 0.55 / 0.64 = 0.14. The prior is narrowed to parameters whose predicted |dV/V| stays
#: below it at every point of the design (calibration.model.packing_bound).
PACKING_VOLUME_RANGE = 1.0 - 0.55 / 0.64


@dataclass(frozen=True)
class Priors:
    """Every prior hyper-parameter (justifications in the module docstring)."""

    chi0_loc: float = 0.1
    chi0_scale: float = 0.04
    chi0_low: float = 0.03
    chi0_high: float = 0.2
    chi1_loc: float = 0.015
    chi1_scale: float = 0.015
    chi1_high: float = 0.1
    log10_p0_loc: float = 31.0
    log10_p0_scale: float = 3.0
    log10_epsM_loc: float = 7.0
    log10_epsM_scale: float = 1.5
    alpha_lag_scale: float = 5.0
    alpha_lag_ref_loc: float = 0.0
    alpha_lag_ref_scale: float = 5.0
    alpha_n_loc: float = 0.5
    alpha_n_scale: float = 0.5
    alpha_scatter: float = 0.02
    sigma_soft_scale: float = 0.01
    sigma_comp_scale: float = 1e-5
    log10_tau_chi_loc: float = 3.0
    log10_tau_chi_scale: float = 1.5
    sigma_series_scale: float = 1e-5
    #: the chi law's spread of time scales over regions (decades, ModelSpec.rate_spread): Uniform(0, this), at most
    #: stzjax.chi_dynamics.RATE_SPREAD_MAX
    rate_spread_max: float = 8.0
    qinv0_prior_scale: float = 0.05
    sigma_diss_scale: float = 1e-3
    #: the sweep likelihood (calibration.sweep_likelihood): relative amplitude noise where the file gives no sigma,
    #: and the prior sd of ln(modulus0 / the reference sweep's modulus) per condition
    sigma_amplitude_scale: float = 0.02
    modulus0_offset_scale: float = 0.01
    #: with the rising loss (CalibrationConfig.rising_loss): the half-normal scale of its rise in Q^-1 from no drive to
    #: the sweeps' strongest drive, the baseline's own scale (qinv0_prior_scale): a loss of the size a baseline can have
    qinv_rise_scale: float = 0.05
    #: the physical criterion that narrows the joint prior (model.packing_bound): |dV/V| <= this at every point
    packing_bound: float = PACKING_VOLUME_RANGE

    @classmethod
    def from_dict(cls, d: dict | None) -> "Priors":
        if not d:
            return cls()
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"unknown prior setting(s) {bad}: choose from {sorted(names)}")
        return cls(**{k: float(v) for k, v in d.items()})

    def distributions(self) -> dict[str, dist.Distribution]:
        """Prior of every global site (the per-pressure alpha sites are built in the model)."""
        chi1 = lambda: dist.TruncatedNormal(self.chi1_loc, self.chi1_scale, low=0.0, high=self.chi1_high)  # noqa: E731
        return {
            "chi0": dist.TruncatedNormal(self.chi0_loc, self.chi0_scale, low=self.chi0_low, high=self.chi0_high),
            "chi1_S": chi1(),
            "chi1_P": chi1(),
            "log10_p0": dist.Normal(self.log10_p0_loc, self.log10_p0_scale),
            "log10_epsM": dist.Normal(self.log10_epsM_loc, self.log10_epsM_scale),
        }

    def describe(self) -> list[str]:
        return [
            f"chi0 ~ TruncatedNormal({self.chi0_loc}, {self.chi0_scale}) on [{self.chi0_low}, {self.chi0_high}]",
            f"chi1_S, chi1_P ~ TruncatedNormal({self.chi1_loc}, {self.chi1_scale}) on [0, {self.chi1_high}]",
            f"log10(p0/Pa) ~ Normal({self.log10_p0_loc}, {self.log10_p0_scale})",
            f"log10 epsM ~ Normal({self.log10_epsM_loc}, {self.log10_epsM_scale})",
            f"free: w_ref / alpha ~ Normal(0, {self.alpha_lag_scale}) per pressure (alpha = w_ref / |z|)",
            f"power: log10 alpha_i = log10 alpha_ref - n log10(p_i/p_ref) + {self.alpha_scatter} eps_i (fixed scatter, "
            f"dex; eps_i ~ Normal(0, 1)), w_ref / alpha_ref ~ Normal({self.alpha_lag_ref_loc}, "
            f"{self.alpha_lag_ref_scale}), n ~ Normal({self.alpha_n_loc}, {self.alpha_n_scale})",
            f"sigma_soft ~ HalfNormal({self.sigma_soft_scale}), sigma_comp ~ HalfNormal({self.sigma_comp_scale}), "
            f"sigma_series ~ HalfNormal({self.sigma_series_scale}) (only where the file gives no sigma)",
            f"with dissipation.csv: Q0^-1 ~ HalfNormal({self.qinv0_prior_scale}) per "
            f"condition (the non-STZ loss), sigma_diss ~ HalfNormal({self.sigma_diss_scale}) where the file gives none",
            f"narrowed to |dV/V| <= {self.packing_bound:.3g} (random loose to random close packing) predicted at "
            f"every point of the design",
            f"with compaction_time.csv or conditions.csv hold_s: log10(tau_chi / s) ~ Normal({self.log10_tau_chi_loc}, "
            f"{self.log10_tau_chi_scale}) (chi's relaxation time at f_ref = 1e-5, one for every condition) and its "
            f"spread over the pack's regions log10_rate_spread ~ Uniform(0, {self.rate_spread_max}) decades (unless "
            "the single-rate law is asked for)",
        ]


__all__ = ["ALPHA_LAWS", "GLOBAL_SITES", "LABELS", "PACKING_VOLUME_RANGE", "PAPER_VALUES", "Priors"]
