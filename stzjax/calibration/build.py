"""build_spec: a ModelSpec from a dataset and a CalibrationConfig. It runs no optimizer: the auto model's mask is
computed at a reference point that the caller gives (auto_reference fits one)."""

from __future__ import annotations

import numpy as np

from ..data import as_dataset
from ..forward import make_forward
from .adapter import auto_mask, auto_tolerances, stz_params_from
from .config import CalibrationConfig
from .fit import fit_map
from .points import CalibrationData
from .spec import ModelSpec
from .sweep_likelihood import sweep_data

#: Restarts of the closed-form MAP at which 'auto' evaluates its mask (auto_reference).
AUTO_MAP_RESTARTS = 8


def _config(config, options) -> CalibrationConfig:
    cfg = CalibrationConfig(model=config) if isinstance(config, str) else (config or CalibrationConfig())
    return cfg.replace(**options)


def build_spec(dataset, config: CalibrationConfig | str | None = None, *, reference: dict | None = None,
               use_nonlinear=None, sweeps=None, **options) -> ModelSpec:
    """ModelSpec from a Dataset (or a path to one) and a CalibrationConfig, passed whole (its model, element,
    alpha_law, priors and solver are what a spec holds; a model name stands for CalibrationConfig(model=name));
    options: config fields applied on top, e.g. `build_spec(ds, "closed", alpha_law="free")`.

    Model 'auto' needs its per-point mask: `use_nonlinear` (a ready boolean mask over the points), or `reference`,
    the constrained values of a closed-form MAP of these data, at which `adapter.auto_mask` computes it
    (auto_reference(dataset, config) fits one). Building a spec never runs an optimizer.

    sweeps: the raw resonance sweeps (stzjax.data.Sweeps) that `dataset` was extracted from; with the config's
    likelihood "sweeps" the spec fits them (calibration.sweep_likelihood), which needs them."""
    cfg = _config(config, options)
    data = CalibrationData.from_dataset(as_dataset(dataset))
    if cfg.likelihood == "sweeps":
        if sweeps is None:
            raise ValueError("likelihood 'sweeps' needs the raw resonance sweeps: stzjax calibrate --sweeps SWEEPS "
                             "--likelihood sweeps (or build_spec(..., sweeps=load_sweeps(SWEEPS)))")
        return ModelSpec(data, make_forward(cfg.model, cfg.element, use_nonlinear, cfg.solver, drive=data.drive),
                         cfg.priors, cfg.alpha_law, sweep_data(sweeps, data, rising_loss=cfg.rising_loss),
                         rate_spread=cfg.rate_spread)
    if cfg.model == "auto" and use_nonlinear is None:
        if reference is None:
            raise ValueError("model 'auto' needs its mask: pass reference= (the values of a closed-form MAP of these "
                             "data, e.g. calibration.auto_reference(dataset, config)) or use_nonlinear= (a mask)")
        use_nonlinear = auto_mask_at(data, reference)
    return ModelSpec(data, make_forward(cfg.model, cfg.element, use_nonlinear, cfg.solver, drive=data.drive),
                     cfg.priors, cfg.alpha_law, rate_spread=cfg.rate_spread)


def auto_mask_at(data: CalibrationData, reference: dict) -> np.ndarray:
    """auto's mask (bool, (n_soft + n_comp,)) at the constrained site values `reference` (a closed-form MAP)."""
    tol = auto_tolerances(data, reference.get("sigma_soft"), reference.get("sigma_comp"))
    return auto_mask(data, stz_params_from(reference), 10.0 ** np.asarray(reference["log10_alpha"]), tol)


def auto_reference(dataset, config: CalibrationConfig | str | None = None, **options) -> dict:
    """The constrained values (numpy) of the closed-form MAP of `dataset` under `config` (its model replaced by
    'closed'; AUTO_MAP_RESTARTS restarts, seed 0): the point at which 'auto' computes its mask."""
    cfg = _config(config, options).replace(model="closed", element=None)
    m = fit_map(build_spec(dataset, cfg), n_restarts=AUTO_MAP_RESTARTS)
    return {k: np.asarray(v) for k, v in m.values.items()}


__all__ = [
    "auto_mask_at", "auto_reference", "build_spec",
]
