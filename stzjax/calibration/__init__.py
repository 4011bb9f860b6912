"""Bayesian calibration of the STZ model (numpyro): MAP (global stage, Adam, Newton), NUTS (Laplace-whitened),
diagnostics, report.

    cfg = CalibrationConfig(model="closed", alpha_law="power")        # one set of defaults
    res = run_calibration("path/to/dataset", cfg, out_dir="results/x")  # -> CalibrationResult
    spec = build_spec(dataset, cfg)                                     # -> ModelSpec (no optimizer runs)
    m = fit_map(spec, cfg.map)                                          # -> MAPResult
    nuts = run_nuts(spec, cfg.nuts, init=m)                             # -> NutsResult

Modules, bottom to top: priors (every prior number), points (the dataset as static arrays), adapter
(stzjax.forward at the observed points; the auto mask), model (the numpyro model), spec (ModelSpec), config
(CalibrationConfig, MapConfig, NutsConfig), fit (the MAP and the Laplace approximation), build (build_spec,
auto_reference), nuts, diagnostics, posterior (post-processing), report, run (orchestration).
"""

from .build import auto_reference, build_spec
from .config import CalibrationConfig, MapConfig, NutsConfig
from .fit import MAPResult, fit_map
from .nuts import NutsResult, run_nuts
from .priors import ALPHA_LAWS, GLOBAL_SITES, Priors
from .run import CalibrationResult, run_calibration
from .spec import ModelSpec

__all__ = ["ALPHA_LAWS", "GLOBAL_SITES", "CalibrationConfig", "CalibrationResult", "MAPResult",
           "MapConfig", "ModelSpec", "NutsConfig", "NutsResult", "Priors", "auto_reference", "build_spec", "fit_map",
           "run_calibration", "run_nuts"]
