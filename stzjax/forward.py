"""The forward dispatcher: one model vocabulary (stzjax.choices), one way to evaluate it.

    fwd = make_forward("nonlinear", element="table")      # or "closed", "linear", "auto"
    obs = fwd(params, cond, f)                            # -> Observables (stzjax.evaluators)
    obs = fwd(params, cond_rows, f, group=row_of_point)   # points grouped by condition row
    obs = observables(params, cond, f, model="closed")    # the same, in one call

Calibration, the scenes, the fidelity map and the CLI all evaluate models through here. "auto" is the
closed form everywhere and the element only where its rule says so: `Forward.element_mask`, the one place the
rule is applied (stzjax.fidelity's error bound against a tolerance: `tol`, default fidelity.DEFAULT_TOL). An
evaluation needs the mask as a static boolean array over the points of the call: `fwd.at(params, cond, f)` fixes
it at a reference point (a calibration fixes it at the closed-form MAP), or an auto Forward with tolerances only
computes it at each call from concrete inputs.

    fwd = make_forward("auto", tol={"softening": 1e-4, "compaction": 1e-7}).at(params, cond, f)
    fwd.use_nonlinear                                     # the mask, (n_points,) bool
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from . import fidelity, resonator
from .choices import DEFAULT_DRIVE, DRIVES, MODELS, check_choice, resolve_element
from .evaluators import Observables, closed_observables, element_observables, table_observables
from .orbit import SolverConfig
from .params import Condition, STZParams, take_rows
from .precision import require_float64
from .solve import is_concrete


@dataclass(frozen=True, eq=False)
class Forward:
    """A forward model: `fwd(params, cond, f, group=None) -> Observables`.

    model: one of stzjax.choices.MODELS. element: "table" or "ode" (how the element is evaluated; see
    stzjax.choices.resolve_element). use_nonlinear (auto only): static boolean mask over the points of a
    call, True where the element is evaluated (None: computed by element_mask at each call, which then needs
    concrete inputs). config: SolverConfig of the "ode" element. tol (auto only): the rule's absolute tolerances,
    a scalar or {observable: tol} (None: fidelity.DEFAULT_TOL). drive: what f is (stzjax.choices.DRIVES; default the
    in-sample strain amplitude of the mode).
    group: None (cond broadcasts against f) or an (n,) int array (cond holds one row per experimental
    condition and point i belongs to row group[i]).
    """

    model: str
    element: str
    use_nonlinear: np.ndarray | None = None
    config: SolverConfig | None = None
    tol: dict | float | None = None
    drive: str = DEFAULT_DRIVE

    def element_mask(self, params: STZParams, cond: Condition, f, observables=("softening", "compaction"),
                     tol=None):
        """Where this model evaluates the element, by its rule (not a fixed mask): bool over the broadcast of
        cond and f. closed: nowhere; linear, nonlinear: everywhere; auto: where the closed form's error bound
        (stzjax.fidelity.needs_nonlinear, over `observables`) exceeds tol (default self.tol, else
        fidelity.DEFAULT_TOL; an array broadcasts per point). jit-able."""
        f = jnp.asarray(f, dtype=float)
        shape = jnp.broadcast_shapes(jnp.shape(f), *(jnp.shape(x) for x in jax.tree_util.tree_leaves(cond)))
        if self.model != "auto":
            return jnp.full(shape, self.model != "closed")
        tol = tol if tol is not None else (self.tol if self.tol is not None else fidelity.DEFAULT_TOL)
        return jnp.broadcast_to(fidelity.needs_nonlinear(params, cond, f, tol, observables, self.drive), shape)

    def at(self, params: STZParams, cond: Condition, f, group=None) -> "Forward":
        """auto with its mask fixed by element_mask at (params, cond, f) (concrete values; group as in a call):
        the mask over the points of that call, flattened. Any other model: itself."""
        if self.model != "auto":
            return self
        c = cond if group is None else take_rows(cond, np.asarray(group, int))
        mask = np.asarray(self.element_mask(params, c, f)).reshape(-1)
        return Forward(self.model, self.element, mask, self.config, self.tol, self.drive)

    def _element(self, params, cond, f, group):
        if self.model == "linear" or self.element == "ode":
            return element_observables(params, take_rows(cond, group), f, kind=self.element_kind,
                                       config=self.config, drive=self.drive)
        return table_observables(params, cond, f, group, drive=self.drive)

    def take(self, idx) -> "Forward":
        """The same model on a subset of a call's points (idx: integer indices into them): auto's fixed mask is cut to
        those points; any other model is itself."""
        if self.model != "auto" or self.use_nonlinear is None:
            return self
        return Forward(self.model, self.element, np.asarray(self.use_nonlinear, bool)[np.asarray(idx, int)],
                       self.config, self.tol, self.drive)

    @property
    def element_kind(self) -> str:
        """The element kind solved (element.KINDS): "linear" for the linear model, else "nonlinear"."""
        return "linear" if self.model == "linear" else "nonlinear"

    def __call__(self, params: STZParams, cond: Condition, f, group=None) -> Observables:
        require_float64("stzjax.forward (model evaluation)", params, cond, f)
        f = jnp.asarray(f, dtype=float)
        group = None if group is None else np.asarray(group, int)
        if self.model == "closed":
            return closed_observables(params, take_rows(cond, group), f, self.drive)
        if self.model in ("linear", "nonlinear"):
            return self._element(params, cond, f, group)
        if self.use_nonlinear is None:
            if not is_concrete((params, cond, f)):
                raise ValueError("model 'auto' with tolerances only needs concrete inputs (its mask selects which "
                                 "points are solved); under jit fix the mask first: fwd.at(params, cond, f)")
            return self.at(params, cond, f, group)(params, cond, f, group)
        out = closed_observables(params, take_rows(cond, group), f, self.drive)
        idx = np.nonzero(np.asarray(self.use_nonlinear, bool))[0]
        if idx.size == 0:
            return out
        shape = jnp.shape(out.softening)
        if group is None:
            rows, f_flat = broadcast_rows(cond, f), jnp.broadcast_to(f, shape).reshape(-1)
            el = self._element(params, take_rows(rows, idx), f_flat[idx], None)
        else:
            el = self._element(params, cond, f[idx], group[idx])
        flat = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, shape).reshape(-1), out)
        merged = {k: getattr(flat, k) if k in ("chi", "x_hat") else getattr(flat, k).at[idx].set(getattr(el, k))
                  for k in Observables.__dataclass_fields__}
        return jax.tree_util.tree_map(lambda x: x.reshape(shape), Observables(**merged))

    @property
    def vectorizable(self) -> bool:
        """True when one evaluation is plain array code (closed form, table): jax.vmap over parameter
        draws costs nothing extra. False for direct ODE solves (lax.map instead: a vmapped batch runs
        as long as its stiffest member)."""
        return self.model == "closed" or (self.model != "linear" and self.element == "table")

    @property
    def label(self) -> str:
        """The model as reports name it: closed, nonlinear (table element), auto (ode element), ...; a stress drive
        is named ("closed, stress drive"), the default strain drive is not."""
        name = self.model if self.model == "closed" else f"{self.model} ({self.element} element)"
        return name if self.drive == DEFAULT_DRIVE else f"{name}, {self.drive} drive"

    def with_element(self, element: str) -> "Forward":
        """The same model with another element evaluation (e.g. "ode" to check a table run)."""
        return make_forward(self.model, element, self.use_nonlinear, self.config, tol=self.tol, drive=self.drive)


def broadcast_rows(cond: Condition, f) -> Condition:
    """cond with every leaf broadcast to the (flattened) shape of cond and f together: one row per point."""
    shape = jnp.broadcast_shapes(jnp.shape(f), *(jnp.shape(x) for x in jax.tree_util.tree_leaves(cond)))
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), shape).reshape(-1), cond)


def make_forward(model: str = "closed", element: str | None = None, use_nonlinear=None,
                 config: SolverConfig | None = None, *, tol=None, drive: str = DEFAULT_DRIVE) -> Forward:
    """Forward model by name (stzjax.choices): model closed|linear|nonlinear|auto, element table|ode (None:
    the model's default). auto only: use_nonlinear, a fixed per-point boolean mask (e.g. Forward.at's), or tol,
    the rule's tolerances (Forward.element_mask; None: fidelity.DEFAULT_TOL). config: the ode element's
    SolverConfig. drive: what f is, "strain" (the default: the mode's in-sample strain amplitude) or "stress"
    (modulus0 f; stzjax.choices.DRIVES)."""
    check_choice("model", model, MODELS)
    check_choice("drive", drive, DRIVES)
    element = resolve_element(model, element)
    if model == "auto":
        if use_nonlinear is not None:
            use_nonlinear = np.asarray(use_nonlinear, bool)
    elif use_nonlinear is not None or tol is not None:
        raise ValueError(f"use_nonlinear and tol (auto's mask and rule) are only meaningful with model 'auto', not "
                         f"{model!r}")
    return Forward(model, element, use_nonlinear, config, tol, drive)


def observables(params: STZParams, cond: Condition, f, model: str = "closed", element: str | None = None, *,
                use_nonlinear=None, config: SolverConfig | None = None, tol=None, group=None,
                drive: str = DEFAULT_DRIVE) -> Observables:
    """Evaluate `model` at (params, cond, f): make_forward(model, element, use_nonlinear, config, tol=tol,
    drive=drive)(params, cond, f, group). jit with model and element static (and auto's mask fixed)."""
    return make_forward(model, element, use_nonlinear, config, tol=tol, drive=drive)(params, cond, f, group)


def resonance_q_inverse(fwd: Forward, params: STZParams, cond: Condition, f, group=None, qinv0=None,
                        obs: Observables | None = None):
    """Q^-1 as a resonance shows it, the half-power width over the peak frequency, at every point: (q_inverse,
    omega_r, ok), each with the points' shape (omega_r in rad/s).

    The single-mode resonator (stzjax.resonator) with the model's own modulus at each drive frequency: fwd's
    first-harmonic modulus at the point's drive f, evaluated at resonator.WIDTH_NODES frequencies across the
    resonance (resonator.width_nodes, from the modulus at cond.omega), and resonator.half_power_width on them.
    qinv0: optional baseline Q0^-1, a loss tangent independent of frequency added to the model's (one per point, or
    per condition row with group). obs: fwd's Observables at (cond, f, group), if already computed. cond, f, group:
    as a call of fwd. Costs WIDTH_NODES more evaluations of fwd."""
    f = jnp.asarray(f, dtype=float)
    if fwd.model == "auto" and fwd.use_nonlinear is None:
        fwd = fwd.at(params, cond, f, group)  # one mask for every sampled frequency (concrete inputs)
    obs = fwd(params, cond, f, group) if obs is None else obs
    shape = jnp.shape(obs.q_inverse)
    rows = broadcast_rows(cond, f) if group is None else take_rows(cond, np.asarray(group, int))
    f_pts = jnp.broadcast_to(f, shape).reshape(-1)
    q0 = 0.0 if qinv0 is None else jnp.asarray(qinv0, dtype=float)
    if qinv0 is not None and group is not None:
        q0 = q0[np.asarray(group, int)]
    q0 = jnp.broadcast_to(q0, shape).reshape(-1)

    def modulus(o):  # complex M / modulus0 with the baseline: M' (1 - i (tan delta + Q0^-1))
        storage = o.modulus_ratio / (1.0 + o.q_inverse**2)
        return storage * (1.0 - 1j * (o.q_inverse + q0)), o.ok

    m_c, ok = modulus(jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, shape).reshape(-1), obs))
    omegas, centre, h = resonator.width_nodes(rows, jnp.real(m_c), -jnp.imag(m_c) / jnp.real(m_c))
    samples = []
    for w in omegas:  # a loop, not vmap: concrete inputs keep the direct element's choice of solver per point
        m_j, ok_j = modulus(fwd(params, resonator.with_omega(rows, w), f_pts))
        samples.append(m_j)
        ok = ok & ok_j
    q, w_r, ok_w = resonator.half_power_width(rows, centre, h, jnp.stack(samples))
    ok = ok & ok_w
    return (jnp.where(ok, q, 0.0).reshape(shape), jnp.where(ok, w_r, 0.0).reshape(shape), ok.reshape(shape))


def at_own_resonance(fwd: Forward, params: STZParams, cond: Condition, f, group=None, qinv0=None):
    """fwd at each point's own resonance: (obs, q_width, omega_r, ok). omega_r is the peak of the single-mode
    resonance with fwd's modulus at the point's drive (resonance_q_inverse, with the baseline qinv0), obs fwd's
    Observables there (cond.omega where the peak was not found, ok False), q_width the resonance's Q^-1. cond, f,
    group: as a call of fwd (the results have the points' shape)."""
    f = jnp.asarray(f, dtype=float)
    if fwd.model == "auto" and fwd.use_nonlinear is None:
        fwd = fwd.at(params, cond, f, group)
    q_w, w_r, ok = resonance_q_inverse(fwd, params, cond, f, group, qinv0)
    shape = jnp.shape(q_w)
    rows = broadcast_rows(cond, f) if group is None else take_rows(cond, np.asarray(group, int))
    w = jnp.where(ok, w_r, jnp.broadcast_to(rows.omega, shape)).reshape(-1)
    obs = fwd(params, resonator.with_omega(rows, w), jnp.broadcast_to(f, shape).reshape(-1))
    obs = jax.tree_util.tree_map(lambda x: x.reshape(shape), obs)
    return obs, q_w, w_r, ok & obs.ok


def prediction_validity(fwd, obs, bounds: dict, tol: dict, mask=None):
    """Is each prediction of fwd valid? (valid, why): valid has obs.x_hat's shape, why is one reason per point ("" where
    valid). obs: fwd's Observables; bounds: fidelity.error_bounds at the same points; tol: {"softening",
    "compaction"}; mask: auto's element mask (True where the element was used). The closed form (closed, linear, and
    auto where it kept the closed form) is valid where its error bounds are within tol and m_hat <= 1 (|m| <= 1 is
    physics; the linearization can exceed it); an element evaluation is valid where it solved (result 0)."""
    x_hat = np.asarray(obs.x_hat).reshape(-1)
    n = x_hat.size
    flat = lambda a: np.broadcast_to(np.asarray(a), np.shape(obs.x_hat)).reshape(-1)  # noqa: E731
    soft_b, comp_b, m_hat, ok = flat(bounds["softening"]), flat(bounds["compaction"]), flat(obs.m_hat), \
        flat(obs.result) == 0
    closed_at = np.ones(n, bool) if fwd.model in ("closed", "linear") else np.zeros(n, bool)
    if fwd.model == "auto":
        closed_at = ~np.asarray(mask, bool).reshape(-1)
    valid = ok.copy()
    why = [""] * n
    for i in np.nonzero(closed_at)[0]:
        reasons = []
        if not soft_b[i] <= tol["softening"]:
            reasons.append(f"softening error bound {soft_b[i]:.2g} > tol {tol['softening']:g}" if np.isfinite(soft_b[i])
                           else f"x_hat = {x_hat[i]:.3g} > 1, the closed form is not trusted")
        elif not comp_b[i] <= tol["compaction"]:
            reasons.append(f"compaction error bound {comp_b[i]:.2g} > tol {tol['compaction']:g}")
        if m_hat[i] > 1.0:
            reasons.append(f"m_hat = {m_hat[i]:.3g} > 1 is impossible (|m| <= 1)")
        if reasons:
            valid[i] = False
            why[i] = "; ".join(reasons)
    return valid.reshape(np.shape(obs.x_hat)), why


__all__ = [
    "Forward", "Observables", "closed_observables", "element_observables", "make_forward", "observables",
    "at_own_resonance", "prediction_validity", "resonance_q_inverse",
]
