"""Hysteresis scene (S-Fig. 3): steady stress-strain loops of the strain-driven S element.

Axes as in the paper: s(t) / (mu0 gamma_hat) against gamma(t) / gamma_hat, with gamma_hat = f
(the strain amplitude k u_hat). The linear element draws ellipses; the nonlinear element bends
them at large drive. The slope of the loop's major axis is the softened modulus.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..params import STZParams, reconstructed_condition
from ..solve import loop, steady_state

F_VALUES = (1e-6, 1e-5, 1e-4)
P_DEFAULT = 0.071e6  # Pa


@dataclasses.dataclass(frozen=True)
class HysteresisScene:
    """Loops (n_f, n) per kind, normalized; plus first-harmonic modulus ratio and tan delta."""

    f: np.ndarray
    p: float
    loops: dict  # kind -> (gamma_norm (n_f, n), s_norm (n_f, n))
    ratio: dict  # kind -> (n_f,)
    tan_delta: dict
    dissipation: dict  # kind -> (n_f,) J/m^3 per cycle


def compute(params: STZParams | None = None, p: float = P_DEFAULT, f=F_VALUES, n: int = 201) -> HysteresisScene:
    params = params if params is not None else STZParams()
    cond = reconstructed_condition("S", p)
    f = jnp.asarray(f, dtype=float)
    loops, ratio, tan_delta, diss = {}, {}, {}, {}
    for kind in ("linear", "nonlinear"):
        _, s, gamma, _, code = jax.vmap(
            lambda fi, kind=kind: loop(params, cond, fi, kind=kind, drive="strain", n=n, with_result=True))(f)
        ss = jax.vmap(lambda fi, kind=kind: steady_state(params, cond, fi, kind=kind, drive="strain"))(f)
        if np.any(np.asarray(code) != 0) or np.any(np.asarray(ss.result) != 0):
            from ..solve import check_result

            check_result(ss)
            raise RuntimeError(f"hysteresis loop solve failed for the {kind} element (codes {np.asarray(code)})")
        fa = np.asarray(f)[:, None]
        loops[kind] = (np.asarray(gamma) / fa, np.asarray(s) / (float(cond.modulus0) * fa))
        ratio[kind], tan_delta[kind] = np.asarray(ss.modulus_ratio), np.asarray(ss.tan_delta)
        diss[kind] = np.asarray(ss.dissipation)
    return HysteresisScene(np.asarray(f), float(p), loops, ratio, tan_delta, diss)


def plot(scene: HysteresisScene):
    from ._style import plt

    fig, axes = plt.subplots(1, len(scene.f), figsize=(4.2 * len(scene.f), 4.2), squeeze=False)
    styles = {"linear": dict(color="C0", lw=1.8, ls="-"), "nonlinear": dict(color="C3", lw=1.4, ls="--")}
    for j, ax in enumerate(axes[0]):
        for kind, (g, s) in scene.loops.items():
            ax.plot(g[j], s[j], label=f"{kind} (mu/mu0={scene.ratio[kind][j]:.3f}, "
                                      f"tan d={scene.tan_delta[kind][j]:.3f})", **styles[kind])
        ax.plot([-1, 1], [-1, 1], color="0.6", lw=0.8, ls=":", label="unperturbed slope mu0")
        ax.set_xlabel(r"$\gamma(t)/\hat\gamma$ (normalized strain)")
        ax.set_ylabel(r"$s(t)/(\mu_0\hat\gamma)$ (normalized stress)")
        ax.set_title(rf"$\hat f = 10^{{{np.log10(scene.f[j]):.0f}}}$", fontsize=10)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.25)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Hysteresis (S-Fig. 3): strain-driven S element, p = {scene.p / 1e6:g} MPa, "
                 r"steady state, $\hat\gamma = \hat f$", fontsize=10)
    fig.tight_layout()
    return fig


def render(out_path, params: STZParams | None = None):
    from ._style import save

    return save(plot(compute(params)), out_path)


__all__ = [
    "F_VALUES", "HysteresisScene", "P_DEFAULT", "compute", "plot", "render"
]
