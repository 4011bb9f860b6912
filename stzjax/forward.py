"""The forward dispatcher: one model vocabulary (stzjax.choices), one way to evaluate it.

    fwd = make_forward("nonlinear", element="table")      # or "closed", "linear", "auto"
    obs = fwd(params, cond, f)                            # -> Observables (stzjax.observables)
    obs = fwd(params, cond_rows, f, group=row_of_point)   # points grouped by condition row
    obs = observables(params, cond, f, model="closed")    # the same, in one call

Calibration, the scenes, the fidelity map and the CLI all evaluate models through here. "auto" is the
closed form everywhere and the element only where a static boolean mask says so (`auto_mask`: the
fidelity rule, stzjax.fidelity, at a tolerance); the mask is over the points of the call.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from . import fidelity
from .choices import MODELS, check_choice, resolve_element
from .observables import (Observables, closed_observables, element_observables, from_steady_state,
                          table_observables)
from .orbit import SolverConfig
from .params import Condition, STZParams, take_rows
from .precision import require_float64


@dataclass(frozen=True, eq=False)
class Forward:
    """A forward model: `fwd(params, cond, f, group=None) -> Observables`.

    model: one of stzjax.choices.MODELS. element: "table" or "ode" (how the element is evaluated; see
    stzjax.choices.resolve_element). use_nonlinear (auto only): static boolean mask over the points of a
    call, True where the element is evaluated. config: SolverConfig of the "ode" element.
    group: None (cond broadcasts against f) or an (n,) int array (cond holds one row per experimental
    condition and point i belongs to row group[i]).
    """

    model: str
    element: str
    use_nonlinear: np.ndarray | None = None
    config: SolverConfig | None = None

    def _element(self, params, cond, f, group):
        if self.model == "linear" or self.element == "ode":
            return element_observables(params, take_rows(cond, group), f, model=self.model_of_element,
                                       config=self.config)
        return table_observables(params, cond, f, group)

    @property
    def model_of_element(self) -> str:
        """The element model solved: "linear" for the linear model, else "nonlinear"."""
        return "linear" if self.model == "linear" else "nonlinear"

    def __call__(self, params: STZParams, cond: Condition, f, group=None) -> Observables:
        require_float64("stzjax.forward (model evaluation)", params, cond, f)
        f = jnp.asarray(f, dtype=float)
        group = None if group is None else np.asarray(group, int)
        if self.model == "closed":
            return closed_observables(params, take_rows(cond, group), f)
        if self.model in ("linear", "nonlinear"):
            return self._element(params, cond, f, group)
        out = closed_observables(params, take_rows(cond, group), f)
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
        """The model as reports name it: closed, nonlinear (table element), auto (ode element), ..."""
        return self.model if self.model == "closed" else f"{self.model} ({self.element} element)"

    def with_element(self, element: str) -> "Forward":
        """The same model with another element evaluation (e.g. "ode" to check a table run)."""
        return make_forward(self.model, element, self.use_nonlinear, self.config)


def broadcast_rows(cond: Condition, f) -> Condition:
    """cond with every leaf broadcast to the (flattened) shape of cond and f together: one row per point."""
    shape = jnp.broadcast_shapes(jnp.shape(f), *(jnp.shape(x) for x in jax.tree_util.tree_leaves(cond)))
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), shape).reshape(-1), cond)


def make_forward(model: str = "closed", element: str | None = None, use_nonlinear=None,
                 config: SolverConfig | None = None) -> Forward:
    """Forward model by name (stzjax.choices): model closed|linear|nonlinear|auto, element table|ode (None:
    the model's default). use_nonlinear: auto's per-point boolean mask (e.g. from auto_mask); required for
    auto, refused otherwise. config: the ode element's SolverConfig."""
    check_choice("model", model, MODELS)
    element = resolve_element(model, element)
    if model == "auto":
        if use_nonlinear is None:
            raise ValueError("model 'auto' needs a per-point boolean mask use_nonlinear (see forward.auto_mask)")
        use_nonlinear = np.asarray(use_nonlinear, bool)
    elif use_nonlinear is not None:
        raise ValueError(f"use_nonlinear is only meaningful with model 'auto', not {model!r}")
    return Forward(model, element, use_nonlinear, config)


def auto_mask(params: STZParams, cond: Condition, f, tol, observables=("softening", "compaction")) -> np.ndarray:
    """auto's per-point mask (flattened over the broadcast of cond and f): True where the closed form's
    error bound (stzjax.fidelity.needs_nonlinear) exceeds tol. Needs concrete inputs."""
    return np.asarray(fidelity.needs_nonlinear(params, cond, jnp.asarray(f, dtype=float), tol, observables)).reshape(-1)


def observables(params: STZParams, cond: Condition, f, model: str = "closed", element: str | None = None, *,
                use_nonlinear=None, config: SolverConfig | None = None, group=None) -> Observables:
    """Evaluate `model` at (params, cond, f): make_forward(model, element, use_nonlinear, config)(params,
    cond, f, group). jit with model and element static."""
    return make_forward(model, element, use_nonlinear, config)(params, cond, f, group)


__all__ = ["Forward", "Observables", "auto_mask", "broadcast_rows", "closed_observables", "element_observables", "from_steady_state",
           "make_forward", "observables", "table_observables"]
