"""Resonance scene (Fig. 1(b)): amplitude of the single-mode resonator against drive frequency
at rising drive, p = 0.141 MPa, S waves.

The drive force F(f) makes the linear resonator's peak strain equal f (stzjax.resonator); F is
held fixed along each sweep. Solid: nonlinear element; dotted: linearized element with the same
chi(f). The downward peak shift and the broadening come from the element alone.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..params import STZParams, reconstructed_condition
from ..resonator import resonance_curve, resonance_omega, sweep_omegas
from ..results import check_result_codes

F_VALUES = (1e-6, 3e-6, 1e-5, 2e-5, 4e-5)
P_DEFAULT = 0.141e6  # Pa


@dataclasses.dataclass(frozen=True)
class ResonanceScene:
    f: np.ndarray  # (n_f,) drive levels
    omega: np.ndarray  # (n_f, n_w) rad/s, sorted per drive level
    strain: dict  # element kind -> (n_f, n_w) strain amplitude k q_hat
    p: float
    omega0: float  # unperturbed fundamental k v0, rad/s


def compute(params: STZParams | None = None, p: float = P_DEFAULT, f=F_VALUES, n: int = 61,
            kinds=("nonlinear", "linear")) -> ResonanceScene:
    params = params if params is not None else STZParams()
    cond = reconstructed_condition("S", p)
    coarse = np.asarray(sweep_omegas(params, cond, n=n, lo=0.80, hi=1.04))
    # The low-drive peaks are narrow (Q ~ 1/tan delta ~ 100): add a fine grid around each
    # drive level's linear resonance so every peak is resolved.
    grids = []
    for fi in f:
        w_r = float(resonance_omega(params, cond, jnp.asarray(fi)))
        grids.append(np.sort(np.concatenate([coarse, w_r * np.linspace(0.985, 1.015, n)])))
    strain = {}
    for kind in kinds:
        rows = []
        for fi, omegas in zip(f, grids):
            st = resonance_curve(params, cond, jnp.asarray(fi), jnp.asarray(omegas), kind=kind)
            check_result_codes(st.result, f"resonance scene (resonator, {kind}, f={fi:g})")
            rows.append(np.asarray(st.strain_amplitude))
        strain[kind] = np.stack(rows)
    omega0 = float(cond.omega)  # reconstructed_condition drives at the fundamental pi v0 / L
    return ResonanceScene(np.asarray(f, dtype=float), np.stack(grids), strain, float(p), omega0)


def plot(scene: ResonanceScene):
    from ._style import plt

    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    cmap = plt.get_cmap("plasma")
    for j, fi in enumerate(scene.f):
        c = cmap(0.85 * j / max(len(scene.f) - 1, 1))
        hz = scene.omega[j] / (2 * np.pi) / 1e3
        ax.plot(hz, scene.strain["nonlinear"][j] / fi, color=c, lw=1.8, label=rf"$\hat f$ = {fi:.0e}")
        if "linear" in scene.strain:
            ax.plot(hz, scene.strain["linear"][j] / fi, color=c, lw=1.0, ls=":")
    ax.axvline(scene.omega0 / (2 * np.pi) / 1e3, color="0.5", lw=0.8, ls="--", label="unperturbed $f_0 = v_0/2L$")
    ax.set_xlabel("drive frequency (kHz)")
    ax.set_ylabel(r"strain amplitude / drive level $k\hat q/\hat f$")
    ax.set_title(f"Resonance curves at rising drive (Fig. 1(b)), S waves, p = {scene.p / 1e6:g} MPa", fontsize=10)
    ax.grid(True, alpha=0.25)
    ax.legend(fontsize=8, title="solid: nonlinear element; dotted: linearized", title_fontsize=8)
    fig.text(0.5, -0.03, r"Drive force F fixed along each sweep, chosen so that the linear resonator's peak strain"
             r" equals $\hat f$; $\chi = \chi(\hat f)$ (Eq. 10).", ha="center", fontsize=8)
    fig.tight_layout()
    return fig


def render(out_path, params: STZParams | None = None):
    from ._style import save

    return save(plot(compute(params)), out_path)


__all__ = [
    "F_VALUES", "P_DEFAULT", "ResonanceScene", "compute", "plot", "render"
]
