"""Compaction scene (Fig. 3 for S waves, S-Fig. 2 for P waves): dV/V against f-hat at 0.141 MPa.

The closed form uses the linear m_hat, which exceeds 1 at large drive (the linearization
failing); the nonlinear element's m_hat stays below 1. Both are drawn (the element kinds asked for, `kinds=`), with
the data points; the drive
range where the closed form is outside its validity (its compaction error bound, stzjax.fidelity, above
VALIDITY_TOL, or m_hat > 1) is shaded.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import fidelity, forward
from ..choices import check_choice
from ..data import Dataset, load_dataset, reconstructed_path
from ..element import KINDS
from ..params import STZParams, reconstructed_alpha, take_rows
from ..jit import compiled
from ..results import check_result_codes


@dataclasses.dataclass(frozen=True)
class CompactionScene:
    """rows: condition rows of the dataset that carry compaction data; arrays (n_rows, n_f). closed: the closed
    form's observables; elements: element kind -> that element's observables (the kinds asked for)."""

    dataset: Dataset
    rows: np.ndarray
    f_grid: np.ndarray
    closed: dict
    elements: dict
    #: (n_rows, n_f) True where the closed form is within its validity (bound <= VALIDITY_TOL and m_hat <= 1)
    closed_valid: np.ndarray | None = None

    @property
    def nonlinear(self) -> dict | None:
        """The nonlinear element's observables, None where that kind was not asked for."""
        return self.elements.get("nonlinear")


#: Absolute tolerance on dV/V for the closed form's validity mark (a tenth of the smallest drawn change).
VALIDITY_TOL = 1e-7


@jax.jit
def _closed_valid(params, conds, f):
    def one(c, fi):
        b = fidelity.error_bounds(params, c, fi)
        return (b["compaction"] <= VALIDITY_TOL) & (forward.closed_observables(params, c, fi).m_hat <= 1.0)

    return jax.vmap(jax.vmap(one, (None, 0)), (0, None))(conds, f)


@jax.jit
def _closed(params, conds, f):
    return jax.vmap(jax.vmap(forward.closed_observables, (None, None, 0)), (None, 0, None))(params, conds, f)


def _element(params, conds, f, kind):
    obs = jax.vmap(jax.vmap(lambda c, fi: forward.element_observables(params, c, fi, kind=kind), (None, 0)), (0, None))
    return obs(conds, f)


def _pick(obs):
    return {k: np.asarray(getattr(obs, k)) for k in ("compaction", "m_hat", "softening", "result")}


def compute(dataset: Dataset | None = None, params: STZParams | None = None, alpha_of_p=reconstructed_alpha,
            f_grid=None, kinds=("nonlinear",), nonlinear: bool | None = None) -> CompactionScene:
    """The scene on the rows of `dataset` (default: the shipped reconstruction) that carry compaction data.

    kinds: element kinds (element.KINDS) drawn beside the closed form: ("nonlinear",) (default), ("nonlinear",
    "linear"), or () for the closed form alone. nonlinear: the earlier spelling, an alias (True: ("nonlinear",),
    False: ()). f_grid: f-hat values (default 41 from 1e-6 to 1e-4)."""
    if nonlinear is not None:
        kinds = ("nonlinear",) if nonlinear else ()
    kinds = tuple(kinds)
    for kind in kinds:
        check_choice("element kind", kind, KINDS)
    ds = dataset if dataset is not None else load_dataset(reconstructed_path())
    params = params if params is not None else STZParams()
    f_grid = np.logspace(-6, -4, 41) if f_grid is None else np.asarray(f_grid, dtype=float)
    rows = np.unique(ds.compaction.cond_idx) if len(ds.compaction) else np.arange(len(ds.conditions.p))
    conds = ds.make_conditions(jnp.asarray(alpha_of_p(ds.pressures), dtype=float))
    conds = take_rows(conds, rows)
    closed = _pick(_closed(params, conds, jnp.asarray(f_grid)))
    elements = {}
    for kind in kinds:
        elements[kind] = _pick(compiled(_element, kind=kind)(params, conds, jnp.asarray(f_grid)))
        check_result_codes(elements[kind]["result"], f"compaction scene ({kind} element)")
    valid = np.asarray(_closed_valid(params, conds, jnp.asarray(f_grid)))
    return CompactionScene(ds, rows, f_grid, closed, elements, valid)


def plot(scene: CompactionScene):
    from ._style import plt

    ds = scene.dataset
    fig, axes = plt.subplots(2, len(scene.rows), figsize=(5.0 * len(scene.rows), 7.0), squeeze=False,
                             sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for j, k in enumerate(scene.rows):
        wave = str(ds.conditions.wave[k])
        p_mpa = float(ds.conditions.p[k]) / 1e6
        ax, axm = axes[0, j], axes[1, j]
        ax.plot(scene.f_grid, 1e6 * scene.closed["compaction"][j], color="C0", lw=1.8,
                label=r"closed form (linear $\hat m$)")
        axm.plot(scene.f_grid, scene.closed["m_hat"][j], color="C0", lw=1.8, label="closed form (linear)")
        for kind, obs in scene.elements.items():
            color, ls = ("C3", "--") if kind == "nonlinear" else ("C2", ":")
            ax.plot(scene.f_grid, 1e6 * obs["compaction"][j], color=color, lw=1.6, ls=ls,
                    label=rf"{kind} element $\hat m$")
            axm.plot(scene.f_grid, obs["m_hat"][j], color=color, lw=1.6, ls=ls, label=f"{kind} element")
        sel = ds.compaction.cond_idx == k
        if np.any(sel):
            sig = ds.compaction.sigma[sel]
            ax.errorbar(ds.compaction.f_hat[sel], 1e6 * ds.compaction.value[sel],
                        yerr=None if np.all(np.isnan(sig)) else 1e6 * np.nan_to_num(sig), fmt="o", ms=4,
                        color="k", mfc="white", capsize=2, lw=0.8, label="data")
        if scene.closed_valid is not None and not scene.closed_valid[j].all():
            bad = scene.f_grid[~scene.closed_valid[j]]
            for a in (ax, axm):
                a.axvspan(bad.min(), bad.max(), color="0.85", zorder=0,
                          label="closed form outside its validity" if a is ax else None)
        ax.set_xscale("log")
        ax.set_ylabel(r"$\Delta V/V(\hat f\to 0)$ ($10^{-6}$)")
        ax.set_title(f"{'shear (S)' if wave == 'S' else 'compressional (P)'} waves, p = {p_mpa:g} MPa"
                     f" — {'Fig. 3' if wave == 'S' else 'S-Fig. 2'}", fontsize=10)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=8, loc="lower left")
        axm.axhline(1.0, color="0.4", lw=0.8, ls=":")
        axm.set_xlabel(r"normalized drive amplitude $\hat f$ (dimensionless)")
        axm.set_ylabel(r"$\hat m$ (amplitude of $m$)")
        axm.set_xscale("log")
        axm.set_yscale("log")
        axm.grid(True, which="both", alpha=0.25)
        axm.legend(fontsize=8, loc="upper left")
    fig.suptitle("Compaction from Eq. 11; |m| <= 1 in the nonlinear element, the linear m_hat exceeds it",
                 fontsize=10)
    fig.tight_layout()
    return fig


def render(out_path, dataset: Dataset | None = None, params: STZParams | None = None):
    from ._style import save

    return save(plot(compute(dataset, params)), out_path)


__all__ = [
    "CompactionScene", "VALIDITY_TOL", "compute", "plot", "render"
]
