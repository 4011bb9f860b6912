"""The numpyro model of the calibration: priors, swappable forward model, likelihood.

The model is composed of short functions, one per block (numpyro-examples style):

    global_parameters  -> STZParams (chi0, chi1_S, chi1_P, log10 p0, log10 epsM)
    alpha_per_pressure -> log10 alpha at every pressure ("free" or hierarchical "power" law)
    forward model      -> (softening, compaction, ok) at every observed point, one batched call
    softening_likelihood / compaction_likelihood -> one Normal per observed point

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
  super-exponential wall (1 - r ~ exp(-2 ln(alpha/w))) next to a flat, prior-dominated tail: with log10 alpha ~
  Normal(4.5, 1.5) NUTS gave 503 divergences and R-hat 1.38 on the shipped data. In z the likelihood is smooth
  through z = 0 (alpha -> infinity, r -> 1) and the geometry is near-Gaussian: 0 divergences. The prior itself:
  |z| = w tau_STZ-like phase lag is half-normal with scale 5, i.e. alpha/w > 0.1 with 95 % probability (alpha ~
  0.1 w would already suppress the softening a hundredfold; 1/tau ~ 1e4 1/s for 0.7 mm glass beads at 0.1 MPa
  against w ~ 3e4 .. 1e5 rad/s) and an e^-ln(alpha/w) tail towards alpha >> w, where the data bound alpha
  from below only (the report says so). The sign of z is not identified: summaries use log10_alpha.
* "power": log10 alpha_i ~ Normal(log10 alpha_ref - n log10(p_i / p_ref), tau) (centred), p_ref the geometric
  mean of the pressures (decorrelates alpha_ref and n), log10 alpha_ref ~ Normal(4.5, 1), n ~ Normal(0.5, 0.5)
  and a FIXED scatter tau = 0.02 dex (Priors.alpha_scatter): the power law is a soft constraint that lets each
  alpha_i deviate from it by ~5 %. tau is not sampled: with six pressures and alpha_i known to 0.01-0.04 dex
  the data only say tau < ~0.03 dex (a sampled HalfNormal(0.1) tau had posterior 0.014 +- 0.012), and a
  sampled tau -> 0 makes a funnel (centred or non-centred alike) that cost divergences. With tau = 0.05 the
  bounded-below-only alpha at the lowest pressure (alpha/w ~ 5.5) still had a sharp lower data wall and gave
  1-4 divergences per 4000 draws; tau = 0.02 ties it to the law and gave none. Set alpha_scatter larger for a
  looser law (expect some divergences), or use "free".
* noise: the file's sigma where given; otherwise one sd per observable family,
  sigma_soft ~ HalfNormal(0.01) (a resonance-frequency resolution of ~0.1-0.5 % in modulus),
  sigma_comp ~ HalfNormal(1e-5) (sub-micrometre height resolution over an 18.5 mm pack).

Forward models (ForwardModel): "closed", "nonlinear" (the nonlinear element, by default read from its
Chebyshev table, stzjax.element_table; element="direct" solves every point with diffrax at every
evaluation) and "auto" (the element only where the fidelity rule says the closed form is not good enough).

A failed solve (nonlinear element, result != 0; with the table: a point outside its domain) sets the log
density to -inf, so that NUTS rejects
the proposal; the number of failed points is recorded in the deterministic site `n_failed` (a scalar: the
mean predictions are not recorded inside the sampled model, run.posterior_predictions computes them after
sampling, vmapped and jitted once).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .. import closed_form as cf
from ..params import STZParams, take_rows

MODELS = ("closed", "nonlinear", "auto")
#: Accepted aliases of model names (stzjax.fidelity.choose_model answers "nonlinear-ode").
MODEL_ALIASES = {"nonlinear-ode": "nonlinear", "nonlinear-table": "nonlinear"}
#: How the nonlinear element is evaluated: its Chebyshev table (stzjax.element_table; default, what makes
#: NUTS affordable) or a direct diffrax solve of every point at every evaluation (the reference; ~7 s per
#: log-density gradient on the shipped data).
ELEMENTS = ("table", "direct")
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
}


def check_model_name(model: str) -> str:
    """The canonical model name ('nonlinear-ode' -> 'nonlinear'); ValueError listing the choices otherwise."""
    model = MODEL_ALIASES.get(model, model)
    if model not in MODELS:
        raise ValueError(f"unknown forward model {model!r}: choose one of {', '.join(MODELS)}")
    return model


def check_element(element: str) -> str:
    if element not in ELEMENTS:
        raise ValueError(f"unknown element evaluation {element!r}: choose one of {', '.join(ELEMENTS)}")
    return element


def check_alpha_law(alpha_law: str) -> str:
    if alpha_law not in ALPHA_LAWS:
        raise ValueError(f"unknown alpha law {alpha_law!r}: choose one of {', '.join(ALPHA_LAWS)}")
    return alpha_law


# --------------------------------------------------------------------------------------------
# Priors
# --------------------------------------------------------------------------------------------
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
    log10_alpha_ref_loc: float = 4.5
    log10_alpha_ref_scale: float = 1.0
    alpha_n_loc: float = 0.5
    alpha_n_scale: float = 0.5
    alpha_scatter: float = 0.02
    sigma_soft_scale: float = 0.01
    sigma_comp_scale: float = 1e-5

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
            f"power: log10 alpha_i ~ Normal(log10 alpha_ref - n log10(p_i/p_ref), {self.alpha_scatter}) (fixed scatter, "
            f"dex), log10 alpha_ref ~ Normal({self.log10_alpha_ref_loc}, {self.log10_alpha_ref_scale}), "
            f"n ~ Normal({self.alpha_n_loc}, {self.alpha_n_scale})",
            f"sigma_soft ~ HalfNormal({self.sigma_soft_scale}), sigma_comp ~ HalfNormal({self.sigma_comp_scale}) "
            "(only where the file gives no sigma)",
        ]


# --------------------------------------------------------------------------------------------
# Data, as static arrays
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CalibrationData:
    """A Dataset flattened into the arrays the model needs (numpy; static under jit).

    Observed points are concatenated softening first, then compaction, so that one batched
    forward call serves both families.
    """

    dataset: object
    pressures: np.ndarray  # (n_p,) Pa
    cond_wave: np.ndarray  # (k,) str
    cond_p: np.ndarray  # (k,) Pa
    cond_omega: np.ndarray  # (k,) rad/s
    cond_pidx: np.ndarray  # (k,) int
    cond_idx: np.ndarray  # (n,) condition row of every observed point
    f: np.ndarray  # (n,)
    n_soft: int
    y_soft: np.ndarray
    y_comp: np.ndarray
    sigma_soft: np.ndarray  # NaN where the file gives none
    sigma_comp: np.ndarray

    @property
    def n_pressures(self) -> int:
        return len(self.pressures)

    @property
    def n_comp(self) -> int:
        return len(self.y_comp)

    @property
    def soft_cond_idx(self) -> np.ndarray:
        return self.cond_idx[: self.n_soft]

    @property
    def comp_cond_idx(self) -> np.ndarray:
        return self.cond_idx[self.n_soft:]

    @property
    def p_ref(self) -> float:
        return float(np.exp(np.mean(np.log(self.pressures))))

    @property
    def omega_ref(self) -> np.ndarray:
        """(n_p,) geometric mean of the drive angular frequencies (rad/s) of the conditions at each pressure."""
        return np.array([np.exp(np.mean(np.log(self.cond_omega[self.cond_pidx == i])))
                         for i in range(self.n_pressures)])

    def conditions(self, alpha_per_pressure):
        """Batched Condition (k,) for traced alpha (1/s) per pressure."""
        return self.dataset.make_conditions(alpha_per_pressure)

    @classmethod
    def from_dataset(cls, ds) -> "CalibrationData":
        soft, comp = ds.softening, ds.compaction
        if len(soft) == 0:
            raise ValueError("the dataset has no softening curves: nothing to calibrate alpha and chi against")
        ct = ds.conditions
        n_comp = 0 if comp is None else len(comp)
        comp_idx = np.asarray(comp.cond_idx, int) if n_comp else np.zeros(0, int)
        comp_f = np.asarray(comp.f_hat, float) if n_comp else np.zeros(0)
        comp_y = np.asarray(comp.value, float) if n_comp else np.zeros(0)
        comp_s = np.asarray(comp.sigma, float) if n_comp else np.zeros(0)
        return cls(
            dataset=ds,
            pressures=np.asarray(ds.pressures, float),
            cond_wave=np.asarray(ct.wave).astype(str),
            cond_p=np.asarray(ct.p, float),
            cond_omega=np.asarray(ct.omega, float),
            cond_pidx=np.asarray(ct.pressure_idx, int),
            cond_idx=np.concatenate([np.asarray(soft.cond_idx, int), comp_idx]),
            f=np.concatenate([np.asarray(soft.f_hat, float), comp_f]),
            n_soft=len(soft),
            y_soft=np.asarray(soft.value, float),
            y_comp=comp_y,
            sigma_soft=np.asarray(soft.sigma, float),
            sigma_comp=comp_s,
        )


# --------------------------------------------------------------------------------------------
# Forward models: (params, cond, f) -> (softening, compaction, ok)
# --------------------------------------------------------------------------------------------
ForwardFn = Callable[[STZParams, object, jax.Array], tuple[jax.Array, jax.Array, jax.Array]]


def closed_forward(params: STZParams, cond, f):
    """The paper's closed form (Eqs. 7-11); never fails."""
    soft = cf.softening(params, cond, f)
    comp = cf.compaction(params, cond, f)
    return soft, comp, jnp.ones(jnp.shape(soft), dtype=bool)


def nonlinear_forward(params: STZParams, cond, f, **solve_kw):
    """The nonlinear element's periodic steady state (stress drive, shooting), stzjax.solve.

    softening = ratio(f) / ratio_closed(0) - 1 (the element tends to the closed form as f -> 0);
    compaction from the element's m_hat. Where the solve fails (result != 0) the outputs are 0
    and ok is False; the model turns that into a rejected proposal.
    """
    from ..forward import element_observables

    kw = {"method": "shooting", **solve_kw}
    # One physics path for every caller: forward.element_observables broadcasts and vmaps the points.
    obs = element_observables(params, cond, f, model="nonlinear", **kw)
    soft, comp = obs.softening, obs.compaction
    ok = (jnp.asarray(obs.result) == 0) & jnp.isfinite(soft) & jnp.isfinite(comp)
    return jnp.where(ok, soft, 0.0), jnp.where(ok, comp, 0.0), ok


def table_forward(params: STZParams, cond, f, group=None):
    """The nonlinear element's steady state from its table (stzjax.element_table); ok is False where the
    point lies outside the table's domain. group: see element_table.steady_state."""
    from .. import element_table

    pts = take_rows(cond, group)
    ss = element_table.steady_state(params, cond, f, group=group)
    comp = cf.compaction_from_m_hat(params, pts, f, ss.m_hat)
    ok = (ss.result == 0) & jnp.isfinite(ss.softening) & jnp.isfinite(comp)
    return jnp.where(ok, ss.softening, 0.0), jnp.where(ok, comp, 0.0), ok


@dataclass(frozen=True, eq=False)
class ForwardModel:
    """A forward model over the observed points: `fm(params, cond, f, group=None) -> (soft, comp, ok)`.

    name: "closed", "nonlinear" or "auto". For "auto", `use_nonlinear` is a static boolean mask
    over the points it is applied to: the nonlinear element is evaluated only there (a static
    gather), the closed form elsewhere. element: "table" or "direct" (ELEMENTS).
    group: None (cond has one row per point) or an (n,) int array (cond has one row per
    experimental condition, point i belongs to row group[i]; the table is then evaluated per
    condition once).
    """

    name: str
    use_nonlinear: np.ndarray | None = None
    solve_kw: dict = field(default_factory=dict)
    element: str = "table"

    def _element(self, params, cond, f, group):
        if self.element == "table":
            return table_forward(params, cond, f, group)
        return nonlinear_forward(params, take_rows(cond, group), f, **self.solve_kw)

    def __call__(self, params, cond, f, group=None):
        f = jnp.asarray(f)
        group = None if group is None else np.asarray(group, int)
        if self.name == "closed":
            return closed_forward(params, take_rows(cond, group), f)
        if self.name == "nonlinear":
            return self._element(params, cond, f, group)
        mask = np.asarray(self.use_nonlinear, bool)
        soft, comp, ok = closed_forward(params, take_rows(cond, group), f)
        idx = np.nonzero(mask)[0]
        if idx.size == 0:
            return soft, comp, ok
        if group is None:
            s_nl, c_nl, ok_nl = self._element(params, take_rows(cond, idx), f[idx], None)
        else:
            s_nl, c_nl, ok_nl = self._element(params, cond, f[idx], group[idx])
        return soft.at[idx].set(s_nl), comp.at[idx].set(c_nl), ok.at[idx].set(ok_nl)

    @property
    def vectorizable(self) -> bool:
        """True when one evaluation is plain array code (closed form, table): jax.vmap over parameter
        draws costs nothing extra. False for direct ODE solves (lax.map instead: a vmapped batch runs
        as long as its stiffest member)."""
        return self.name == "closed" or self.element == "table"

    @property
    def label(self) -> str:
        """The model as reports name it: closed, nonlinear (table|direct), auto (table|direct)."""
        return self.name if self.name == "closed" else f"{self.name} ({self.element} element)"


def make_forward(model: str, use_nonlinear=None, solve_kw: dict | None = None, element: str = "table") -> ForwardModel:
    """Forward model by name. `use_nonlinear` (auto only): boolean mask over the observed points
    (softening points first, then compaction), e.g. from stzjax.fidelity.choose_model. element: how the
    nonlinear element is evaluated ("table" or "direct"; solve_kw applies to "direct")."""
    model = check_model_name(model)
    check_element(element)
    if model == "auto":
        if use_nonlinear is None:
            raise ValueError("model 'auto' needs a per-point boolean mask use_nonlinear (see auto_mask)")
        use_nonlinear = np.asarray(use_nonlinear, bool)
    elif use_nonlinear is not None:
        raise ValueError(f"use_nonlinear is only meaningful with model='auto', not {model!r}")
    return ForwardModel(model, use_nonlinear, dict(solve_kw or {}), element)


#: The auto model solves the nonlinear element where the closed form's error bound
#: (stzjax.fidelity.error_bounds) exceeds the data's noise sd divided by this factor.
AUTO_TOL_FRACTION = 1.0 / 3.0


def auto_tolerances(data: "CalibrationData", sigma_soft=None, sigma_comp=None) -> np.ndarray:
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
    from ..fidelity import needs_nonlinear  # noqa: PLC0415

    cond = take_rows(data.conditions(jnp.asarray(alpha_per_pressure)), data.cond_idx)
    f = jnp.asarray(data.f)
    tol = auto_tolerances(data) if tol is None else np.broadcast_to(np.asarray(tol, float), f.shape)
    is_soft = np.arange(f.shape[0]) < data.n_soft
    m_soft = np.asarray(needs_nonlinear(params, cond, f, jnp.asarray(tol), observables=("softening",)))
    m_comp = np.asarray(needs_nonlinear(params, cond, f, jnp.asarray(tol), observables=("compaction",)))
    return np.where(is_soft, m_soft, m_comp).astype(bool)


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ModelSpec:
    """Everything static about one calibration problem; `spec.model` is the numpyro model."""

    data: CalibrationData
    forward: ForwardModel
    priors: Priors = Priors()
    alpha_law: str = "free"
    #: 'auto' built by build_spec without a mask: the closed-form MAP values (constrained, numpy) the mask was
    #: computed at (auto_mask); None otherwise.
    auto_reference: dict | None = None

    def __post_init__(self):
        check_alpha_law(self.alpha_law)
        if self.alpha_law == "power" and self.data.n_pressures < 2:
            raise ValueError(
                f"alpha_law='power' needs softening at >= 2 pressures to estimate the exponent n; this dataset has "
                f"{self.data.n_pressures} ({self.data.pressures / 1e6} MPa). Use alpha_law='free' (one alpha per pressure)."
            )

    @property
    def fit_sigma_soft(self) -> bool:
        return bool(np.any(~np.isfinite(self.data.sigma_soft)))

    @property
    def fit_sigma_comp(self) -> bool:
        return self.data.n_comp > 0 and bool(np.any(~np.isfinite(self.data.sigma_comp)))

    def model(self, y_soft=None, y_comp=None):
        stz_model(self, y_soft=y_soft, y_comp=y_comp)

    def closed(self) -> "ModelSpec":
        """The same problem with the closed-form forward model (self if it is one already): prior draws and the
        (un)constraining transforms do not depend on the forward model, and the closed form traces in
        milliseconds where an ODE model compiles for seconds."""
        if self.forward.name == "closed":
            return self
        return ModelSpec(self.data, make_forward("closed"), self.priors, self.alpha_law)

    @property
    def observed(self) -> dict:
        """The observed values as model keyword arguments."""
        kw = {"y_soft": jnp.asarray(self.data.y_soft)}
        if self.data.n_comp:
            kw["y_comp"] = jnp.asarray(self.data.y_comp)
        return kw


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
    a_ref = numpyro.sample("log10_alpha_ref", dist.Normal(priors.log10_alpha_ref_loc, priors.log10_alpha_ref_scale))
    n = numpyro.sample("alpha_n", dist.Normal(priors.alpha_n_loc, priors.alpha_n_scale))
    law = a_ref - n * jnp.log10(jnp.asarray(pressures) / p_ref)
    with numpyro.plate("pressure", n_p):
        return numpyro.sample("log10_alpha", dist.Normal(law, priors.alpha_scatter))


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


def stz_model(spec: ModelSpec, y_soft=None, y_comp=None):
    """Joint model of all softening curves (every pressure, S and P) and the compaction curves."""
    data, priors = spec.data, spec.priors
    params = global_parameters(priors)
    log10_alpha = alpha_per_pressure(priors, data, spec.alpha_law)
    cond = data.conditions(10.0 ** log10_alpha)
    soft, comp, ok = spec.forward(params, cond, jnp.asarray(data.f), group=data.cond_idx)
    n_failed = numpyro.deterministic("n_failed", jnp.sum(~ok))
    # A failed solve is a rejected proposal, not a data point.
    numpyro.factor("solver_failure", jnp.where(n_failed > 0, -jnp.inf, 0.0))
    ns = data.n_soft
    softening_likelihood(soft[:ns], noise_sd("sigma_soft", data.sigma_soft, priors.sigma_soft_scale), y_soft)
    if data.n_comp:
        compaction_likelihood(comp[ns:], noise_sd("sigma_comp", data.sigma_comp, priors.sigma_comp_scale), y_comp)


def build_spec(dataset, model: str = "closed", *, alpha_law: str = "free", priors: Priors | dict | None = None,
               use_nonlinear=None, solve_kw: dict | None = None, element: str = "table") -> ModelSpec:
    """ModelSpec from a Dataset (or a path to one). model 'auto' with use_nonlinear=None gets its mask
    from `auto_mask` at the closed-form MAP (see fit.fit_map). element: "table" or "direct" (ELEMENTS)."""
    model = check_model_name(model)
    check_alpha_law(alpha_law)
    ds = _as_dataset(dataset)
    data = CalibrationData.from_dataset(ds)
    pri = priors if isinstance(priors, Priors) else Priors.from_dict(priors)
    ref = None
    if model == "auto" and use_nonlinear is None:
        from .fit import fit_map  # noqa: PLC0415

        ref = fit_map(ModelSpec(data, make_forward("closed"), pri, alpha_law), n_restarts=8)  # the closed-form MAP
        tol = auto_tolerances(data, ref.values.get("sigma_soft"), ref.values.get("sigma_comp"))
        use_nonlinear = auto_mask(data, ref.stz_params(), 10.0 ** np.asarray(ref.values["log10_alpha"]), tol)
    return ModelSpec(data, make_forward(model, use_nonlinear, solve_kw, element), pri, alpha_law,
                     auto_reference=None if ref is None else dict(ref.values))


def _as_dataset(dataset):
    if isinstance(dataset, (str, bytes)) or hasattr(dataset, "__fspath__"):
        from ..data import load_dataset  # noqa: PLC0415

        return load_dataset(dataset)
    return dataset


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


def stz_params_from(values: dict) -> STZParams:
    """STZParams from a dict of (scalar) site values."""
    return STZParams(chi0=values["chi0"], chi1_S=values["chi1_S"], chi1_P=values["chi1_P"],
                     log10_p0=values["log10_p0"], epsM=10.0 ** values["log10_epsM"])


def predict_points(spec: ModelSpec, values: dict, cond_idx, f, forward: ForwardModel | None = None):
    """(softening, compaction, ok) at arbitrary (condition row, f) points for one parameter set.

    forward defaults to spec.forward; an 'auto' forward's mask must then match the points."""
    params = stz_params_from(values)
    cond = spec.data.conditions(10.0 ** jnp.asarray(values["log10_alpha"]))
    return (forward or spec.forward)(params, cond, jnp.asarray(f), group=np.asarray(cond_idx))
