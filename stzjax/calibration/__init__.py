"""Bayesian calibration of the STZ model (numpyro): MAP by optax, NUTS, diagnostics, report.

    fit_map(dataset, model="closed", n_restarts=32, seed=0, ...) -> MAPResult
    run_calibration(dataset_path, model="closed", out_dir=None, num_warmup=1000, num_samples=1000,
                    num_chains=4, seed=0, alpha_law="free", progress_bar=False, ...) -> CalibrationResult
"""

from .fit import MAPResult, fit_map
from .model import ALPHA_LAWS, MODELS, ModelSpec, Priors, build_spec, make_forward
from .nuts import NutsResult, run_nuts
from .run import CalibrationResult, run_calibration

__all__ = ["ALPHA_LAWS", "MODELS", "CalibrationResult", "MAPResult", "ModelSpec", "NutsResult", "Priors",
           "build_spec", "fit_map", "make_forward", "run_calibration", "run_nuts"]
