"""CalibrationConfig: every choice of a calibration run, with one set of defaults, validated once.

The CLI (`stzjax fit|calibrate|compare`), `inference/calibrate.py` and `run_calibration` all build one:

    cfg = CalibrationConfig(model="nonlinear", num_samples=2000)
    cfg = CalibrationConfig.from_toml("inference/reconstructed_closed.toml")
    cfg = cfg.replace(seed=1)

A TOML config holds any field below (and a [priors] table with any field of calibration.Priors);
an unknown key is an error that names the file and lists the allowed keys.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..choices import MODELS, check_choice, resolve_element
from ..orbit import SolverConfig
from .priors import ALPHA_LAWS, Priors


CHAIN_METHODS = ("parallel", "vectorized")


@dataclass(frozen=True)
class CalibrationConfig:
    """How to calibrate: forward model, alpha law, priors, MAP and NUTS settings, outputs.

    model, element: stzjax.choices (element None: the model's default, the table for nonlinear/auto).
    alpha_law: "power" (hierarchical power law alpha(p), the default) or "free" (one alpha per pressure).
    num_warmup, num_samples, num_chains, seed, target_accept_prob, forward_mode_differentiation: NUTS.
    chain_method: "parallel" (a chain per device, pmap), "vectorized" (vmap on one device) or None (parallel
    when there is a device per chain and the forward model is plain array code: calibration.nuts).
    n_restarts: MAP restarts (the best of fit_map's prior draws); map_steps: Adam steps before Newton (None: 300, or
    200 for a polish);
    map_from_closed: start the MAP from the closed-form MAP and polish it (None: for direct ODE solves).
    n_curve_draws: posterior draws behind the predictive curves of the report; figures: write PNGs.
    progress: progress bars (None: on when stderr is a terminal and CI is unset).
    dataset, out_dir: the dataset folder (None: the shipped one) and the report folder (None: none written).
    priors: a Priors; solver: the SolverConfig of "ode" element solves (Python only, not TOML).
    """

    model: str = "closed"
    element: str | None = None
    alpha_law: str = "power"
    num_warmup: int = 1000
    num_samples: int = 1000
    num_chains: int = 4
    seed: int = 0
    target_accept_prob: float = 0.9
    forward_mode_differentiation: bool = False
    chain_method: str | None = None
    n_restarts: int = 16
    map_steps: int | None = None
    map_from_closed: bool | None = None
    n_curve_draws: int = 200
    figures: bool = True
    progress: bool | None = None
    dataset: str | None = None
    out_dir: str | None = None
    priors: Priors = field(default_factory=Priors)
    solver: SolverConfig | None = None

    def __post_init__(self):
        check_choice("model", self.model, MODELS)
        resolve_element(self.model, self.element)
        check_choice("alpha law", self.alpha_law, ALPHA_LAWS)
        for name in ("num_warmup", "num_samples", "num_chains", "n_restarts", "n_curve_draws"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if name == "num_warmup" else 1):
                raise ValueError(f"{name} must be an integer >= {0 if name == 'num_warmup' else 1}, got {v!r}")
        if self.chain_method is not None:
            check_choice("chain method", self.chain_method, CHAIN_METHODS)
        if not 0.0 < float(self.target_accept_prob) < 1.0:
            raise ValueError(f"target_accept_prob must be in (0, 1), got {self.target_accept_prob!r}")
        if isinstance(self.priors, dict):
            object.__setattr__(self, "priors", Priors.from_dict(self.priors))

    @property
    def resolved_element(self) -> str:
        return resolve_element(self.model, self.element)

    def replace(self, **changes) -> "CalibrationConfig":
        """A copy with `changes` (names checked)."""
        names = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(changes) - names)
        if bad:
            raise TypeError(f"unknown calibration option(s) {bad}: choose from {sorted(names)}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, d: dict, where: str = "config") -> "CalibrationConfig":
        """From a plain dict (e.g. parsed TOML); `where` names the source in errors."""
        allowed = sorted(f.name for f in dataclasses.fields(cls) if f.name != "solver")
        bad = sorted(set(d) - set(allowed))
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; allowed: {allowed}")
        try:
            return cls(**d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None

    @classmethod
    def from_toml(cls, path) -> "CalibrationConfig":
        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ValueError(f"{path}: cannot read the config: {e}") from None
        return cls.from_dict(doc, where=str(path))


__all__ = ["CHAIN_METHODS", "CalibrationConfig"]
