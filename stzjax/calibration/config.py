"""CalibrationConfig: every choice of a calibration run, with one set of defaults, validated once; MapConfig and
NutsConfig inside it hold the MAP's and the sampler's settings and are passed whole to fit_map and run_nuts.

The CLI (`stzjax fit|calibrate|compare|design`), `inference/calibrate.py` and `run_calibration` all build one:

    cfg = CalibrationConfig(model="nonlinear", nuts=NutsConfig(num_samples=2000))
    cfg = CalibrationConfig.from_toml("inference/reconstructed_closed.toml")
    cfg = cfg.replace(seed=1, num_samples=500)        # a nested field by its own name

A TOML config holds any top-level field below, a [map] table (MapConfig), a [nuts] table (NutsConfig) and a
[priors] table (calibration.Priors). The common MAP and NUTS fields may also sit at the top level under the names
of FLAT_FIELDS (num_warmup, num_samples, num_chains, n_restarts, ...: the CLI's flags); an unknown key is an
error that names the file and lists the allowed keys.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..choices import LIKELIHOODS, MODELS, check_choice, resolve_element
from ..orbit import SolverConfig
from .diagnostics import ESS_MIN
from .priors import ALPHA_LAWS, Priors


CHAIN_METHODS = ("parallel", "vectorized")


def _replace_checked(obj, what: str, changes: dict):
    names = {f.name for f in dataclasses.fields(obj)}
    bad = sorted(set(changes) - names)
    if bad:
        raise TypeError(f"unknown {what} option(s) {bad}: choose from {sorted(names)}")
    return dataclasses.replace(obj, **changes)


def _check_counts(obj, names, minimum=1):
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {v!r}")


@dataclass(frozen=True)
class MapConfig:
    """How calibration.fit_map searches for the MAP.

    n_restarts: the starts kept from the global stage (the best of n_global prior draws of the log density);
    num_steps: Adam steps before Newton (None: 300, or 200 for the polish of the ODE route); learning_rate: Adam's;
    newton_steps / extra_newton_steps: Newton iterations over all restarts / then for the best one alone;
    decrement_tol: the Newton decrement (nats) at which a restart has converged; lbfgs_steps: optional optax L-BFGS
    between Adam and Newton (0: off); include_paper_start: the paper's values as one more start (off: they made the
    shipped data). from_closed (run_calibration's route, not fit_map's): start an ODE model's MAP from the
    closed-form MAP and polish it (None: for direct ODE solves, which cannot be vmapped over restarts cheaply).
    """

    n_restarts: int = 16
    n_global: int = 1024
    num_steps: int | None = None
    learning_rate: float = 0.1
    newton_steps: int = 30
    extra_newton_steps: int = 200
    decrement_tol: float = 1e-4
    lbfgs_steps: int = 0
    include_paper_start: bool = False
    from_closed: bool | None = None

    def __post_init__(self):
        _check_counts(self, ("n_restarts",))
        _check_counts(self, ("n_global", "newton_steps", "extra_newton_steps", "lbfgs_steps"), minimum=0)
        if self.num_steps is not None:
            _check_counts(self, ("num_steps",), minimum=0)

    def replace(self, **changes) -> "MapConfig":
        """A copy with `changes` (names checked)."""
        return _replace_checked(self, "MAP", changes)


@dataclass(frozen=True)
class NutsConfig:
    """How calibration.run_nuts samples (numpyro's NUTS kernel and MCMC runner settings, plus the project's checks).

    num_warmup, num_samples, num_chains; chain_method: "parallel" (a chain per device, pmap), "vectorized" (vmap
    on one device) or None (parallel when there is a device per chain and the forward model is plain array code);
    target_accept_prob, max_tree_depth, dense_mass, forward_mode_differentiation: numpyro.infer.NUTS's.
    start_scale: chains start at draws from N(MAP, start_scale^2 Sigma) (Sigma: the Laplace covariance);
    max_retries, retry_warmup_factor: a frozen chain is rerun at most max_retries times with the warm-up times
    retry_warmup_factor; divergence_remedy: run every chain again (continued, step size re-adapted) at
    REMEDY_TARGET_ACCEPT where more than DIVERGENT_SHARE of the draws diverged; ess_target, max_extensions: where
    the bulk or tail ESS of a summary parameter is below ess_target (the report's check, diagnostics.ESS_MIN), or an
    R-hat above diagnostics.RHAT_MAX, every chain is continued without a new warm-up, at most max_extensions times
    (0: never). init_jitter, laplace_mass, regularize_mass_matrix: the unwhitened route only (run_nuts with a dict
    or None as init; kept for comparison).
    """

    num_warmup: int = 1000
    num_samples: int = 1000
    num_chains: int = 4
    chain_method: str | None = None
    target_accept_prob: float = 0.9
    max_tree_depth: int = 10
    dense_mass: bool = True
    forward_mode_differentiation: bool = False
    start_scale: float = 1.0
    max_retries: int = 2
    retry_warmup_factor: int = 2
    divergence_remedy: bool = True
    ess_target: int = ESS_MIN
    max_extensions: int = 2
    init_jitter: float = 1e-3
    laplace_mass: bool = True
    regularize_mass_matrix: bool = False

    def __post_init__(self):
        _check_counts(self, ("num_samples", "num_chains", "max_tree_depth", "retry_warmup_factor"))
        _check_counts(self, ("num_warmup", "max_retries", "max_extensions", "ess_target"), minimum=0)
        if self.chain_method is not None:
            check_choice("chain method", self.chain_method, CHAIN_METHODS)
        if not 0.0 < float(self.target_accept_prob) < 1.0:
            raise ValueError(f"target_accept_prob must be in (0, 1), got {self.target_accept_prob!r}")

    def replace(self, **changes) -> "NutsConfig":
        """A copy with `changes` (names checked)."""
        return _replace_checked(self, "NUTS", changes)


#: Top-level names of nested fields (the CLI's flags, and the flat keys of older TOML configs): name -> (group,
#: field of that group's config).
FLAT_FIELDS = {
    "num_warmup": ("nuts", "num_warmup"),
    "num_samples": ("nuts", "num_samples"),
    "num_chains": ("nuts", "num_chains"),
    "chain_method": ("nuts", "chain_method"),
    "target_accept_prob": ("nuts", "target_accept_prob"),
    "forward_mode_differentiation": ("nuts", "forward_mode_differentiation"),
    "n_restarts": ("map", "n_restarts"),
    "map_steps": ("map", "num_steps"),
    "map_from_closed": ("map", "from_closed"),
}
_GROUPS = {"map": MapConfig, "nuts": NutsConfig}


@dataclass(frozen=True)
class CalibrationConfig:
    """How to calibrate: forward model, alpha law, priors, the MAP's and the sampler's settings, outputs.

    model, element: stzjax.choices (element None: the model's default, the table for nonlinear/auto).
    alpha_law: "power" (hierarchical power law alpha(p), the default) or "free" (one alpha per pressure).
    likelihood: with raw resonance sweeps, "extracted" (the points stzjax.extract fits to the peaks, the default)
    or "sweeps" (every resonance curve: calibration.sweep_likelihood; the closed model only).
    rising_loss: with the sweep likelihood, a non-STZ loss that rises with drive beside the baseline, Q0^-1_c + c f_hat
    with c >= 0 (one c for the dataset; calibration.sweep_likelihood). Off by default: the baseline alone.
    rate_spread: with a compaction time series, sample the chi law's spread of time scales over the pack's regions
    (log10_rate_spread, MODEL.md section 8b; the default); False: the single-rate law (`--single-rate`).
    seed: the MAP's global stage, the chains and the report's predictive draws.
    map: a MapConfig (fit_map); nuts: a NutsConfig (run_nuts).
    n_curve_draws: posterior draws behind the predictive curves of the report; figures: write PNGs.
    progress: progress bars (None: on when stderr is a terminal and CI is unset).
    dataset, out_dir: the dataset folder (None: the shipped one) and the report folder (None: none written).
    priors: a Priors; solver: the SolverConfig of "ode" element solves (Python only, not TOML).
    """

    model: str = "closed"
    element: str | None = None
    alpha_law: str = "power"
    likelihood: str = "extracted"
    rising_loss: bool = False
    rate_spread: bool = True
    seed: int = 0
    map: MapConfig = field(default_factory=MapConfig)
    nuts: NutsConfig = field(default_factory=NutsConfig)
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
        check_choice("likelihood", self.likelihood, LIKELIHOODS)
        if self.rising_loss and self.likelihood != "sweeps":
            raise ValueError("rising_loss (a non-STZ loss rising with drive) is a term of the sweep likelihood: use it "
                             "with likelihood 'sweeps' (stzjax calibrate --sweeps SWEEPS --likelihood sweeps "
                             "--rising-loss)")
        _check_counts(self, ("n_curve_draws",))
        for name, cls in (("priors", Priors), *_GROUPS.items()):
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, cls.from_dict(v) if cls is Priors else cls(**v))
            elif not isinstance(v, cls):
                raise TypeError(f"{name} must be a {cls.__name__} (or a dict of its fields), got {type(v).__name__}")

    @property
    def resolved_element(self) -> str:
        return resolve_element(self.model, self.element)

    def replace(self, **changes) -> "CalibrationConfig":
        """A copy with `changes`: any field, or a field of `map` / `nuts` by its FLAT_FIELDS name (names checked)."""
        names = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(changes) - names - set(FLAT_FIELDS))
        if bad:
            raise TypeError(f"unknown calibration option(s) {bad}: choose from {sorted(names | set(FLAT_FIELDS))}")
        nested = {g: {} for g in _GROUPS}
        top = {}
        for k, v in changes.items():
            if k in FLAT_FIELDS:
                g, name = FLAT_FIELDS[k]
                nested[g][name] = v
            else:
                top[k] = v
        for g, sub in nested.items():
            if sub:
                base = top.get(g, getattr(self, g))
                base = _GROUPS[g](**base) if isinstance(base, dict) else base
                top[g] = base.replace(**sub)
        return dataclasses.replace(self, **top)

    @classmethod
    def from_dict(cls, d: dict, where: str = "config") -> "CalibrationConfig":
        """From a plain dict (e.g. parsed TOML, with optional [map], [nuts] and [priors] tables, and the flat names
        of FLAT_FIELDS); `where` names the source in errors."""
        allowed = sorted({f.name for f in dataclasses.fields(cls) if f.name != "solver"} | set(FLAT_FIELDS))
        bad = sorted(set(d) - set(allowed))
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; allowed: {allowed}")
        for g, c in _GROUPS.items():
            if g in d:
                if not isinstance(d[g], dict):
                    raise ValueError(f"{where}: [{g}] must be a table of {c.__name__} fields")
                fields = sorted(f.name for f in dataclasses.fields(c))
                bad = sorted(set(d[g]) - set(fields))
                if bad:
                    raise ValueError(f"{where}: unknown key(s) {bad} in [{g}]; allowed: {fields}")
            clash = sorted(k for k, (gg, name) in FLAT_FIELDS.items() if gg == g and k in d and name in d.get(g, {}))
            if clash:
                raise ValueError(f"{where}: {clash} given both at the top level and in [{g}]")
        try:
            return cls().replace(**d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None

    @classmethod
    def from_toml(cls, path) -> "CalibrationConfig":
        return cls.from_dict(read_toml(path), where=str(path))


def read_toml(path) -> dict:
    """A config file's parsed TOML (before validation: CalibrationConfig.from_dict); ValueError names the file."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: cannot read the config: {e}") from None


__all__ = [
    "CHAIN_METHODS", "CalibrationConfig", "MapConfig", "NutsConfig", "read_toml",
]
