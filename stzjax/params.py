"""Parameters as PyTrees: the STZ material (global) and one experimental condition.

Both are equinox Modules, so they pass through `jax.jit`, `jax.vmap` and `jax.grad`
like any PyTree. All values are SI (Pa, s, m, kg/m^3) unless a field says otherwise.

The wave type is stored as a float leaf `is_p` (0.0 for shear S, 1.0 for compressional P)
rather than a static string, so that one batched `Condition` can hold S and P rows and be
vmapped in a single compiled call.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

SQRT3 = math.sqrt(3.0)
WAVES = ("S", "P")

#: Paper's defaults (MODEL.md section 4).
PAPER_LOG10_P0 = math.log10(2.2e31)
DEFAULT_L = 18.5e-3  # m, pack height
DEFAULT_RHO = 2.4e3  # kg/m^3, grain density rho_G (the paper's modulus is rho_G v^2)
DEFAULT_GRAIN_DIAMETER = 0.7e-3  # m


class STZParams(eqx.Module):
    """Global STZ / material parameters (dimensionless unless stated).

    eps0: STZ core size relative to grain size (paper: 1.5, fixed).
    epsZ: void volume of an STZ, enters Omega = eps0 / (epsZ p) (paper: 0.5, fixed).
    chi0: compactivity at vanishing drive (paper: 0.065).
    chi1_S: compactivity increase at saturating shear drive (paper: 0.02).
    chi1_P: compactivity increase at saturating compressional drive (paper: 0.013).
    log10_p0: log10 of the pressure scale p0 of Eq. 10, p0 in Pa (paper: log10 2.2e31 = 31.34).
    epsM: Ising-like STZ-STZ volume interaction of Eq. 11 (paper: 1.9e7).
    s0_over_p: yield stress scale s0 divided by pressure p (convention 0.5; enters only the
        nonlinear element through the factor 1 - m s / s0).
    """

    eps0: Array | float = 1.5
    epsZ: Array | float = 0.5
    chi0: Array | float = 0.065
    chi1_S: Array | float = 0.02
    chi1_P: Array | float = 0.013
    log10_p0: Array | float = PAPER_LOG10_P0
    epsM: Array | float = 1.9e7
    s0_over_p: Array | float = 0.5

    def chi1(self, is_p: Array | float) -> Array:
        """chi1 for the wave of a condition (is_p = 0 for S, 1 for P)."""
        return jnp.where(is_p > 0.5, self.chi1_P, self.chi1_S)


class Condition(eqx.Module):
    """One experimental condition: a wave type at one confining pressure and drive frequency.

    is_p: 0.0 for shear (S) waves, 1.0 for compressional (P) waves.
    p: confining axial pressure, Pa (> 0).
    modulus0: unperturbed modulus of the wave, Pa (mu0 for S, M0 for P), = rho v0^2.
    omega: angular drive frequency w, rad/s (default pi v0 / L: the fundamental, lambda = 2 L).
    alpha: STZ event rate alpha = 2 R0 / tau, 1/s.
    rho: density used in modulus = rho v^2, kg/m^3 (the paper uses the grain density).
    L: pack height, m.

    Every field may be a scalar or an array of a common shape (a batch of conditions).
    """

    is_p: Array | float
    p: Array | float
    modulus0: Array | float
    omega: Array | float
    alpha: Array | float
    rho: Array | float = DEFAULT_RHO
    L: Array | float = DEFAULT_L

    @property
    def v0(self) -> Array:
        """Unperturbed wave speed sqrt(modulus0 / rho), m/s."""
        return jnp.sqrt(self.modulus0 / self.rho)



def take_rows(cond: Condition, idx) -> Condition:
    """cond with every array leaf indexed by idx (rows of a batched Condition; scalar leaves, shared by all
    rows, unchanged). idx=None returns cond."""
    if idx is None:
        return cond
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[idx] if jnp.ndim(x) else x, cond)


def wave_code(wave: str) -> float:
    """'S' -> 0.0, 'P' -> 1.0; anything else is a ValueError naming the value."""
    w = str(wave).strip().upper()
    if w not in WAVES:
        raise ValueError(f"unknown wave {wave!r}: expected 'S' (shear) or 'P' (compressional)")
    return float(WAVES.index(w))


def fundamental_omega(v0, L=DEFAULT_L):
    """Angular frequency of the fundamental mode of a pack of height L: 2 pi v0 / (2 L), rad/s."""
    return jnp.pi * jnp.asarray(v0) / L


def make_condition(
    wave: str,
    p: float,
    alpha: float,
    *,
    v0: float | None = None,
    modulus0: float | None = None,
    omega: float | None = None,
    rho: float = DEFAULT_RHO,
    L: float = DEFAULT_L,
) -> Condition:
    """Build a `Condition` from physical inputs (SI units), with checks.

    Give exactly one of `v0` (m/s) or `modulus0` (Pa). `omega` (rad/s) defaults to the
    fundamental pi v0 / L. Arrays are accepted for p, alpha, v0, modulus0 and omega (broadcast).
    The checks need concrete values: inside jit / grad build `Condition(...)` directly, or
    replace a leaf with `eqx.tree_at` (e.g. a traced alpha).
    """
    if (v0 is None) == (modulus0 is None):
        raise ValueError("give exactly one of v0 (m/s) or modulus0 (Pa)")
    import numpy as np

    for name, val in (("p", p), ("alpha", alpha), ("v0", v0), ("modulus0", modulus0),
                      ("omega", omega), ("rho", rho), ("L", L)):
        if val is None:
            continue
        arr = np.asarray(val, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"argument {name} must be finite, got {val!r}")
        if np.any(arr <= 0):
            raise ValueError(f"argument {name} must be > 0, got {val!r}")
    if modulus0 is None:
        modulus0 = rho * jnp.asarray(v0, dtype=float) ** 2
    modulus0 = jnp.asarray(modulus0, dtype=float)
    if omega is None:
        omega = fundamental_omega(jnp.sqrt(modulus0 / rho), L)
    shape = jnp.broadcast_shapes(jnp.shape(p), jnp.shape(alpha), jnp.shape(modulus0), jnp.shape(omega))
    as_arr = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), shape)  # noqa: E731
    return Condition(
        is_p=as_arr(wave_code(wave)),
        p=as_arr(p),
        modulus0=as_arr(modulus0),
        omega=as_arr(omega),
        alpha=as_arr(alpha),
        rho=as_arr(rho),
        L=as_arr(L),
    )


# The reconstruction's laws (MODEL.md section 7 and the data issue): the paper prints no wave
# speeds or alpha values, so the shipped dataset and the scenes use these stated magnitudes.
RECON_P_REF = 0.141e6  # Pa
RECON_VS_REF = 180.0  # m/s, v_s0 at RECON_P_REF
RECON_VP_OVER_VS = 1.7
RECON_ALPHA_REF = 1.0e5  # 1/s at RECON_P_REF
RECON_ALPHA_EXPONENT = 0.5  # alpha ~ p^-n
RECON_PRESSURES_MPA = (0.071, 0.141, 0.283, 0.566, 1.131, 2.263)


def reconstructed_v0(wave: str, p):
    """Reconstruction's unperturbed wave speed, m/s: v_s0 = 180 (p / 0.141 MPa)^(1/4), v_p0 = 1.7 v_s0."""
    vs = RECON_VS_REF * (jnp.asarray(p, dtype=float) / RECON_P_REF) ** 0.25
    return vs * (RECON_VP_OVER_VS if wave_code(wave) == 1.0 else 1.0)


def reconstructed_alpha(p, alpha_ref=RECON_ALPHA_REF, n=RECON_ALPHA_EXPONENT, p_ref=RECON_P_REF):
    """Power-law STZ rate alpha_ref (p / p_ref)^(-n), 1/s (p in Pa)."""
    return alpha_ref * (jnp.asarray(p, dtype=float) / p_ref) ** (-n)


def reconstructed_condition(wave: str, p, **kw) -> Condition:
    """`make_condition` with the reconstruction's v0(p) and alpha(p) (p in Pa)."""
    kw.setdefault("alpha", reconstructed_alpha(p))
    return make_condition(wave, p, v0=reconstructed_v0(wave, p), **kw)


__all__ = [
    "Condition", "DEFAULT_GRAIN_DIAMETER", "DEFAULT_L", "DEFAULT_RHO", "PAPER_LOG10_P0", "RECON_ALPHA_EXPONENT",
    "RECON_ALPHA_REF", "RECON_PRESSURES_MPA", "RECON_P_REF", "RECON_VP_OVER_VS", "RECON_VS_REF", "STZParams",
    "WAVES", "fundamental_omega", "make_condition", "reconstructed_alpha", "reconstructed_condition",
    "reconstructed_v0", "take_rows",
]
