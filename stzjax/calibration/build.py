"""build_spec: a ModelSpec from a dataset and the calibration's choices (the auto model's mask included)."""

from __future__ import annotations

import numpy as np

from ..choices import check_choice, resolve_element
from ..data import load_dataset
from ..forward import make_forward
from ..orbit import SolverConfig
from .adapter import auto_mask, auto_tolerances, stz_params_from
from .fit import fit_map
from .points import CalibrationData
from .priors import ALPHA_LAWS, Priors
from .spec import ModelSpec

#: Restarts of the closed-form MAP at which 'auto' evaluates its mask.
AUTO_MAP_RESTARTS = 8


def build_spec(dataset, model: str = "closed", *, alpha_law: str = "power", priors: Priors | dict | None = None,
               use_nonlinear=None, element: str | None = None, solver: SolverConfig | None = None,
               closed_reference: dict | None = None) -> ModelSpec:
    """ModelSpec from a Dataset (or a path to one). model and element: stzjax.choices (element None: the
    model's default, the table for nonlinear/auto). Model 'auto' with use_nonlinear=None gets its mask from
    `adapter.auto_mask` at the closed-form MAP (8 restarts; closed_reference: the constrained values of a
    closed-form MAP already fitted to these data, used instead). solver: the SolverConfig of "ode" elements."""
    check_choice("alpha law", alpha_law, ALPHA_LAWS)
    ds = load_dataset(dataset) if isinstance(dataset, (str, bytes)) or hasattr(dataset, "__fspath__") else dataset
    data = CalibrationData.from_dataset(ds)
    pri = priors if isinstance(priors, Priors) else Priors.from_dict(priors)
    ref = None
    resolve_element(model, element)  # the names, checked before the auto MAP
    if model == "auto" and use_nonlinear is None:
        ref = closed_reference
        if ref is None:
            ref = fit_map(ModelSpec(data, make_forward("closed"), pri, alpha_law), n_restarts=AUTO_MAP_RESTARTS).values
        tol = auto_tolerances(data, ref.get("sigma_soft"), ref.get("sigma_comp"))
        use_nonlinear = auto_mask(data, stz_params_from(ref), 10.0 ** np.asarray(ref["log10_alpha"]), tol)
    return ModelSpec(data, make_forward(model, element, use_nonlinear, solver), pri, alpha_law,
                     auto_reference=None if ref is None else dict(ref))


__all__ = ["AUTO_MAP_RESTARTS", "build_spec"]
