"""Softening scene (Fig. 2 for S waves, S-Fig. 1 for P waves): d_mu/mu against f-hat.

Data points come from a dataset folder (default: the shipped reconstruction); curves are the
model at given parameters (default: the paper's), one per pressure, with the dataset's wave
speeds and drive frequencies. alpha(p) is not printed in the paper: the default is the
reconstruction's power law (stzjax.params.reconstructed_alpha), which the caption states.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import closed_form as cf
from ..data import Dataset, load_dataset, reconstructed_path
from ..forward import element_observables, make_forward
from ..params import STZParams, reconstructed_alpha, take_rows
from ..results import check_result_codes


#: Scene tolerance on d_mu/mu: a tenth of a percent, below the line width of the figure.
SCENE_TOL = 1e-3


@dataclasses.dataclass(frozen=True)
class SofteningScene:
    """Arrays of the figure, (n_cond, n_f) on f_grid; data as in dataset.softening.

    curves: the least model meeting `tol` at each point (auto's rule, forward.Forward.element_mask);
    closed: the closed form everywhere; nonlinear: mask of the points computed with the element.
    """

    dataset: Dataset
    f_grid: np.ndarray
    curves: np.ndarray
    closed: np.ndarray
    nonlinear: np.ndarray
    alpha: np.ndarray  # (n_cond,) 1/s used for each condition row
    tol: float


_softening_grid = jax.jit(jax.vmap(jax.vmap(cf.softening, (None, None, 0)), (None, 0, None)))


@jax.jit
def _mask_grid(params, conds, f, tol):
    rule = make_forward("auto")
    one = lambda c, fi: rule.element_mask(params, c, fi, ("softening",), tol=tol)  # noqa: E731
    return jax.vmap(jax.vmap(one, (None, 0)), (0, None))(conds, f)


_element_points = jax.jit(jax.vmap(element_observables, (None, 0, 0)))


def compute(dataset: Dataset | None = None, params: STZParams | None = None, alpha_of_p=reconstructed_alpha,
            f_grid=None, tol: float = SCENE_TOL) -> SofteningScene:
    """Model curves for every condition of the dataset: the closed form where the fidelity rule
    says it is within `tol` of the nonlinear element, the element's steady state elsewhere."""
    ds = dataset if dataset is not None else load_dataset(reconstructed_path())
    params = params if params is not None else STZParams()
    f_grid = np.logspace(-6.3, -3.9, 60) if f_grid is None else np.asarray(f_grid, dtype=float)
    alpha_p = np.asarray(alpha_of_p(ds.pressures), dtype=float)
    conds = ds.make_conditions(jnp.asarray(alpha_p))
    f_j = jnp.asarray(f_grid)
    closed = np.asarray(_softening_grid(params, conds, f_j))
    mask = np.asarray(_mask_grid(params, conds, f_j, tol))
    curves = closed.copy()
    if mask.any():
        rows, cols = np.nonzero(mask)
        obs = _element_points(params, take_rows(conds, rows), f_j[cols])
        check_result_codes(obs.result, "softening scene (nonlinear element)")
        curves[rows, cols] = np.asarray(obs.softening)
    return SofteningScene(ds, f_grid, curves, closed, mask, alpha_p[ds.conditions.pressure_idx], tol)


def plot(scene: SofteningScene):
    from ._style import plt, pressure_colors

    ds = scene.dataset
    waves = [w for w in ("S", "P") if np.any(ds.conditions.wave == w)]
    fig, axes = plt.subplots(1, len(waves), figsize=(5.2 * len(waves), 4.2), squeeze=False)
    colors = pressure_colors(list(np.round(ds.pressures / 1e6, 3)))
    for ax, wave in zip(axes[0], waves):
        for k in np.flatnonzero(ds.conditions.wave == wave):
            p_mpa = round(float(ds.conditions.p[k]) / 1e6, 3)
            c = colors[p_mpa]
            ax.plot(scene.f_grid, 100 * scene.curves[k], color=c, lw=1.8, label=f"{p_mpa:g} MPa")
            if scene.nonlinear[k].any():
                ax.plot(scene.f_grid, 100 * scene.closed[k], color=c, lw=0.9, ls=":")
                # where the closed form leaves its validity (the fidelity rule), the element takes over
                i = int(np.argmax(scene.nonlinear[k]))
                ax.plot(scene.f_grid[i], 100 * scene.closed[k][i], marker="x", ms=6, color=c, ls="none")
            rows = ds.softening.cond_idx == k
            if np.any(rows):
                sig = ds.softening.sigma[rows]
                ax.errorbar(ds.softening.f_hat[rows], 100 * ds.softening.value[rows],
                            yerr=None if np.all(np.isnan(sig)) else 100 * np.nan_to_num(sig),
                            fmt="o", ms=4, color=c, mfc="white", capsize=2, lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel(r"normalized drive amplitude $\hat f$ (strain, dimensionless)")
        sym = r"\mu" if wave == "S" else "M"
        ax.set_ylabel(rf"$\Delta {sym}/{sym}(\hat f\to 0)$ (%)")
        ax.set_title(f"{'shear (S)' if wave == 'S' else 'compressional (P)'} waves"
                     f" — {'Fig. 2' if wave == 'S' else 'S-Fig. 1'}")
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(title="pressure p (dotted: closed form, Eq. 8, past x:\nwhere it leaves its validity)", fontsize=8,
                  title_fontsize=7, loc="lower left")
    synthetic = bool(ds.metadata.get("synthetic", False))
    fig.suptitle("Softening: points = " + ("reconstructed data (synthetic, not measured)" if synthetic
                                            else "measured data") + "; lines = least model within "
                 f"{scene.tol:g} (closed form, nonlinear element where needed), paper parameters",
                 fontsize=10)
    fig.text(0.5, -0.02, r"$\alpha(p)$ from the reconstruction's law $10^5\,(p/0.141\,\mathrm{MPa})^{-1/2}$ s$^{-1}$"
             r" (the paper gives no values); drive at the fundamental $\omega = \pi v_0/L$.",
             ha="center", fontsize=8)
    fig.tight_layout()
    return fig


def render(out_path, dataset: Dataset | None = None, params: STZParams | None = None):
    from ._style import save

    return save(plot(compute(dataset, params)), out_path)


__all__ = [
    "SCENE_TOL", "SofteningScene", "compute", "plot", "render"
]
