"""The calibration's view of the forward model: site values -> STZParams, and (softening, compaction, ok)
at the observed points through stzjax.forward (one batched call; points grouped by condition row), and the
compaction time series through stzjax.chi_dynamics (`series_predictions`).

`auto_mask` is the calibration's use of the fidelity rule: softening points test the softening bound,
compaction points the compaction bound, each against noise sd / 3 (AUTO_TOL_FRACTION).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..chi_dynamics import ChiLaw, series_dV_rel
from ..forward import Forward
from ..forward import auto_mask as auto_mask_of
from ..params import STZParams, take_rows
from .points import CalibrationData

#: The auto model solves the nonlinear element where the closed form's error bound
#: (stzjax.fidelity.error_bounds) exceeds the data's noise sd divided by this factor.
AUTO_TOL_FRACTION = 1.0 / 3.0


def stz_params_from(values: dict) -> STZParams:
    """STZParams from a dict of (scalar) site values."""
    return STZParams(chi0=values["chi0"], chi1_S=values["chi1_S"], chi1_P=values["chi1_P"],
                     log10_p0=values["log10_p0"], epsM=10.0 ** values["log10_epsM"])


def point_predictions(forward: Forward, params: STZParams, cond, f, group=None):
    """(softening, compaction, ok) of `forward` at the points; softening and compaction are 0 where ok is
    False (a failed solve, or a point outside the element table), which the model turns into a rejected
    proposal."""
    obs = forward(params, cond, jnp.asarray(f), group=group)
    ok = obs.ok
    return jnp.where(ok, obs.softening, 0.0), jnp.where(ok, obs.compaction, 0.0), ok


def series_predictions(params: STZParams, cond, law: ChiLaw, data: CalibrationData):
    """(dV_rel, ok) at the compaction time-series rows, each (n_series,), in data order: the closed-form averaged
    chi law solved exactly per level (stzjax.chi_dynamics.series_dV_rel), vmapped over the conditions with a
    series; cond: the batched Condition of every condition row. ok False: the law's root was not found (a
    rejected proposal, as a failed solve)."""
    rows = take_rows(cond, data.series_rows)
    dv, ok = jax.vmap(lambda c, plan: series_dV_rel(params, c, law, plan))(rows, data.series_plan)
    take = jnp.asarray(data.series_take)
    return dv.reshape(-1)[take], ok.reshape(-1)[take]


def auto_tolerances(data: CalibrationData, sigma_soft=None, sigma_comp=None) -> np.ndarray:
    """Per-point absolute tolerance of the auto mask: noise sd / 3 (AUTO_TOL_FRACTION). The noise sd is the
    file's sigma where given, else the family's fitted sd (sigma_soft / sigma_comp, e.g. the MAP's)."""
    def fam(file_sigma, fitted):
        s = np.asarray(file_sigma, float)
        if np.all(np.isfinite(s)):
            return s
        if fitted is None:
            raise ValueError("the file gives no sigma for some points: pass the fitted noise sd (e.g. the MAP's)")
        return np.where(np.isfinite(s), s, float(fitted))

    return AUTO_TOL_FRACTION * np.concatenate([fam(data.sigma_soft, sigma_soft), fam(data.sigma_comp, sigma_comp)
                                               if data.n_comp else np.zeros(0)])


def auto_mask(data: CalibrationData, params: STZParams, alpha_per_pressure, tol=None) -> np.ndarray:
    """Per-point mask (True = nonlinear element) at reference values (the closed-form MAP), from
    stzjax.fidelity.needs_nonlinear: softening points test the softening bound, compaction points the
    compaction bound, each against its own tolerance (default auto_tolerances(data): noise sd / 3)."""
    cond = take_rows(data.conditions(jnp.asarray(alpha_per_pressure)), data.cond_idx)
    f = jnp.asarray(data.f)
    tol = auto_tolerances(data) if tol is None else np.broadcast_to(np.asarray(tol, float), f.shape)
    is_soft = np.arange(f.shape[0]) < data.n_soft
    m_soft = auto_mask_of(params, cond, f, jnp.asarray(tol), ("softening",))
    m_comp = auto_mask_of(params, cond, f, jnp.asarray(tol), ("compaction",))
    return np.where(is_soft, m_soft, m_comp).astype(bool)


__all__ = ["AUTO_TOL_FRACTION", "auto_mask", "auto_tolerances", "point_predictions", "series_predictions",
           "stz_params_from"]
