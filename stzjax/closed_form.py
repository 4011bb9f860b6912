"""Closed-form linear STZ response (MODEL.md section 3; paper Eqs. 7-11 and S1-S3).

Pure `jax.numpy` functions of `(params, cond, f)`. `f` is the drive amplitude f-hat, by default the strain
amplitude (stzjax.choices.DRIVES; `drive="stress"` reads it as a stress in units of modulus0); any shape that
broadcasts with the condition's fields. Only the functions of the stress amplitude (x_hat, m_hat_linear,
compaction) depend on the drive convention: chi(f) of Eq. 10, and so the modulus, the softening and Q^-1, are
functions of f itself. Every function is jit-, vmap- and grad-able.

Time dependence is e^{-i w t}, so a lossy modulus has Im mu* < 0.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .choices import DEFAULT_DRIVE, DRIVES, check_choice
from .params import SQRT3, Condition, STZParams


def wave_factors(cond: Condition) -> tuple[Array, Array]:
    """(c_k, c_f): plastic-strain factor of Eq. 5 (2 for S, sqrt 3 for P) and the drive
    divisor of Eq. 10 / S3 (1 for S, sqrt 3 for P)."""
    is_p = jnp.asarray(cond.is_p) > 0.5
    return jnp.where(is_p, SQRT3, 2.0), jnp.where(is_p, SQRT3, 1.0)


def omega_stz(params: STZParams, cond: Condition) -> Array:
    """Omega = eps0 / (epsZ p), 1/Pa."""
    return params.eps0 / (params.epsZ * cond.p)


def chi(params: STZParams, cond: Condition, f) -> Array:
    """Compactivity chi(f) = chi0 + chi1 tanh[(p0/p)^(1/6) f / c_f] (Eq. 10, S3)."""
    _, c_f = wave_factors(cond)
    # (p0/p)^(1/6) in log space: p0 ~ 1e31 Pa would lose nothing, but this keeps grads clean.
    scale = 10.0 ** ((params.log10_p0 - jnp.log10(cond.p)) / 6.0)
    return params.chi0 + params.chi1(cond.is_p) * jnp.tanh(scale * jnp.asarray(f) / c_f)


def kappa_of_chi(params: STZParams, cond: Condition, chi_value) -> Array:
    """kappa = c_k modulus0 eps0 Omega exp(-1/chi) / chi, so that beta = alpha (1 + kappa)."""
    c_k, _ = wave_factors(cond)
    return c_k * cond.modulus0 * params.eps0 * omega_stz(params, cond) * jnp.exp(-1.0 / chi_value) / chi_value


def kappa(params: STZParams, cond: Condition, f) -> Array:
    """kappa at drive f (dimensionless)."""
    return kappa_of_chi(params, cond, chi(params, cond, f))


def beta(params: STZParams, cond: Condition, f) -> Array:
    """beta = alpha (1 + kappa), 1/s."""
    return cond.alpha * (1.0 + kappa(params, cond, f))


def complex_modulus(params: STZParams, cond: Condition, f) -> Array:
    """mu*(w) = modulus0 (alpha - i w) / (beta - i w), Pa (complex; Im < 0 for loss)."""
    b = beta(params, cond, f)
    return cond.modulus0 * (cond.alpha - 1j * cond.omega) / (b - 1j * cond.omega)


def response(params: STZParams, cond: Condition, f, v) -> Array:
    """Traveling-wave response A(v) of Eq. 7 at trial speed v (m/s); complex, dimensionless."""
    b = beta(params, cond, f)
    v0sq = cond.modulus0 / cond.rho
    v2 = jnp.asarray(v) ** 2
    w = cond.omega
    return (b - 1j * w) * v2 / ((v0sq * cond.alpha - v2 * b) - 1j * w * (v0sq - v2))


def modulus_ratio(params: STZParams, cond: Condition, f) -> Array:
    """mu / mu0 = (alpha^2 + w^2) / (alpha beta + w^2) (Eq. 8), = 1 / (mu0 Re[1/mu*])."""
    a, w = cond.alpha, cond.omega
    return (a**2 + w**2) / (a * beta(params, cond, f) + w**2)


def wave_speed(params: STZParams, cond: Condition, f) -> Array:
    """Wave speed that maximizes |A(v)|: v = v0 sqrt(mu/mu0), m/s."""
    return cond.v0 * jnp.sqrt(modulus_ratio(params, cond, f))


def softening(params: STZParams, cond: Condition, f) -> Array:
    """d_mu/mu = mu(f)/mu(f -> 0) - 1 (Fig. 2, S-Fig. 1), <= 0.

    Written as alpha^2 (kappa(0) - kappa(f)) / (alpha beta(f) + w^2), exactly equal to the
    ratio minus one but without the cancellation of 1 - 1 at small f.
    """
    a, w = cond.alpha, cond.omega
    k0 = kappa(params, cond, 0.0)
    kf = kappa(params, cond, f)
    return a**2 * (k0 - kf) / (a**2 * (1.0 + kf) + w**2)


def q_inverse(params: STZParams, cond: Condition, f) -> Array:
    """Internal friction Q^-1 = tan delta = -Im mu* / Re mu* = w alpha kappa / (alpha beta + w^2) (dimensionless,
    >= 0): the STZ part of the loss, the width of the resonance peak (full width at half power / f_r).

    Where alpha >> w the softening saturates in alpha but Q^-1 ~ w kappa / (alpha (1 + kappa)) keeps falling as
    1/alpha: the loss is what pins alpha there."""
    a, w = cond.alpha, cond.omega
    return w * a * kappa(params, cond, f) / (a * beta(params, cond, f) + w**2)


def stress_amplitude(cond: Condition, f) -> Array:
    """s_hat = modulus0 * f, Pa: the stress amplitude of drive f read as a stress in units of modulus0 (drive
    "stress", and the stress-driven element's own coordinate)."""
    return cond.modulus0 * jnp.asarray(f)


def modulus_magnitude_ratio(params: STZParams, cond: Condition, chi_value) -> Array:
    """|mu*| / modulus0 = sqrt((alpha^2 + w^2) / (beta^2 + w^2)) at compactivity chi_value (<= 1)."""
    a, w = cond.alpha, cond.omega
    b = a * (1.0 + kappa_of_chi(params, cond, chi_value))
    return jnp.sqrt((a**2 + w**2) / (b**2 + w**2))


def stress_amplitude_for_strain(params: STZParams, cond: Condition, f, chi_value=None) -> Array:
    """s_hat = |mu*| f, Pa: the stress amplitude of the linear element whose strain amplitude is f (for the linear
    element the stress- and strain-driven elements then coincide). chi_value: the compactivity of mu* (default
    chi(f))."""
    chi_value = chi(params, cond, f) if chi_value is None else chi_value
    return modulus_magnitude_ratio(params, cond, chi_value) * stress_amplitude(cond, f)


def drive_stress(params: STZParams, cond: Condition, f, drive: str = DEFAULT_DRIVE) -> Array:
    """The closed form's stress amplitude s_hat (Pa) at drive f: |mu*| f for drive "strain" (f the strain
    amplitude), modulus0 f for drive "stress"."""
    check_choice("drive", drive, DRIVES)
    if drive == "stress":
        return stress_amplitude(cond, f)
    return stress_amplitude_for_strain(params, cond, f)


def x_hat(params: STZParams, cond: Condition, f, drive: str = DEFAULT_DRIVE) -> Array:
    """Amplitude of x = Omega s / chi, the argument of cosh and tanh; |x| << 1 is the linear regime."""
    return omega_stz(params, cond) * drive_stress(params, cond, f, drive) / chi(params, cond, f)


def m_hat_linear(params: STZParams, cond: Condition, f, drive: str = DEFAULT_DRIVE) -> Array:
    """Linear amplitude of m: alpha Omega s_hat / (chi sqrt(alpha^2 + w^2)). Can exceed 1:
    that is the linearization failing, not physics."""
    a, w = cond.alpha, cond.omega
    return a * x_hat(params, cond, f, drive) / jnp.sqrt(a**2 + w**2)


def stz_density(chi_value) -> Array:
    """Steady-state STZ density Lambda = 2 exp(-1/chi)."""
    return 2.0 * jnp.exp(-1.0 / chi_value)


def volume_excess(params: STZParams, chi_value, m_hat) -> Array:
    """V/V0 - 1 = Lambda epsZ - (Lambda^2 / 2)(1 + m_hat^2) epsM (Eq. 11)."""
    lam = stz_density(chi_value)
    return lam * params.epsZ - 0.5 * lam**2 * (1.0 + m_hat**2) * params.epsM


def compaction_from_m_hat(params: STZParams, cond: Condition, f, m_hat) -> Array:
    """dV/V = V(f)/V(f -> 0) - 1 for a given m_hat(f) (linear or from the nonlinear element).

    The reference state f -> 0 has m_hat = 0 in every model, so the same formula serves both.
    """
    ex_f = volume_excess(params, chi(params, cond, f), m_hat)
    ex_0 = volume_excess(params, chi(params, cond, 0.0), 0.0)
    return (ex_f - ex_0) / (1.0 + ex_0)


def compaction(params: STZParams, cond: Condition, f, drive: str = DEFAULT_DRIVE) -> Array:
    """dV/V(f) with the linear m_hat (Eq. 11; Fig. 3, S-Fig. 2), negative for compaction."""
    return compaction_from_m_hat(params, cond, f, m_hat_linear(params, cond, f, drive))


def storage_loss(params: STZParams, cond: Condition, f) -> tuple[Array, Array]:
    """(mu', mu'') = (Re mu*, -Im mu*), Pa; the steady stress of gamma_hat sin(wt) drive is
    gamma_hat (mu' sin wt + mu'' cos wt)."""
    mu = complex_modulus(params, cond, f)
    return jnp.real(mu), -jnp.imag(mu)


__all__ = [
    "beta", "chi", "compaction", "drive_stress", "compaction_from_m_hat", "complex_modulus", "kappa", "kappa_of_chi",
    "m_hat_linear", "modulus_magnitude_ratio", "modulus_ratio", "omega_stz", "q_inverse", "response", "softening",
    "storage_loss", "stress_amplitude", "stress_amplitude_for_strain", "stz_density", "volume_excess", "wave_factors",
    "wave_speed", "x_hat"
]
