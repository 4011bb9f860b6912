"""Single-mode resonator with the STZ element as its spring (MODEL.md section 5; Fig. 1(b)).

    rho q'' = -k s + F cos(w t),   k = pi / L,   gamma = k q,   s = modulus0 (gamma - gpl),

with the element's m and gpl equations (element.stz_rates) driven by that s. rho = cond.rho (the
paper's grain density), L = cond.L. With the linearized element the steady amplitude is exactly
q_hat = F / |k^2 mu*(w) - rho w^2| (e^{-i w t}; closed_form.complex_modulus at the drive frequency).

Drive-force <-> f mapping (a convention of this project)
---------------------------------------------------------
f sets chi = closed_form.chi(params, cond, f) and the drive force: F is chosen so that the LINEAR
resonator's strain amplitude k q_hat at its own resonance (the minimum over w of
|k^2 mu*(w) - rho w^2|, with that chi) equals f:

    F(f) = (f / k) min_w |k^2 mu*(w; chi(f)) - rho w^2|          (drive_force)

F is then held fixed while the drive frequency is swept (as a fixed source voltage in the
experiment). At small f the nonlinear resonator's peak strain is f; at larger f the element's
nonlinearity (cosh, tanh, 1 - m s/s0) shifts and flattens the peak. "Rising drive" = increasing f.

Nondimensional form (tau = w t / 2 pi; Q = k q / f; G = gpl / f; r = w0 / w, w0 = k v0;
Fn = F / (k modulus0 f)): states [Q, dQ/dtau, u = m / m_scale, G, Ic, Is] with
  Q'' = (2 pi r)^2 (-(Q - G) + Fn cos 2 pi tau), and the element at s / (modulus0 f) = Q - G;
Ic, Is = int Q cos, int Q sin over the last period, so q_hat = (2 f / k) sqrt(Ic^2 + Is^2).
The system is odd under (tau + 1/2, y -> -y), so stzjax.orbit.shoot applies (4 unknowns).
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from . import closed_form as cf
from .element import TWO_PI, amplitude, check_model_drive, compress_amplitude, element_args, stz_rates
from .params import Condition, STZParams
from .orbit import SolverConfig, shoot, transient
from .jit import compiled
from .results import Result
from .solve import resolve_config, rhs_per_step

N_DYN_RES = 4
N_AUX_RES = 2


def wavenumber(cond: Condition) -> Array:
    """k = pi / L, 1/m (fundamental mode, lambda = 2 L)."""
    return jnp.pi / cond.L


def with_omega(cond: Condition, omega) -> Condition:
    """The condition at another (drive) angular frequency."""
    return eqx.tree_at(lambda c: c.omega, cond, jnp.asarray(omega, dtype=float) * jnp.ones_like(cond.omega))


def _dyn_stiffness(params, cond, f, omega):
    """k^2 mu*(w) - rho w^2 (complex, Pa/m^2)."""
    k = wavenumber(cond)
    mu = cf.complex_modulus(params, with_omega(cond, omega), f)
    return k**2 * mu - cond.rho * jnp.asarray(omega) ** 2


def resonance_omega(params: STZParams, cond: Condition, f, n_iter: int = 12) -> Array:
    """argmin_w |k^2 mu*(w) - rho w^2| of the linear resonator at chi(f), rad/s (Newton on the
    derivative of the squared modulus, from w0 sqrt(mu/mu0))."""
    k = wavenumber(cond)
    w_start = k * cond.v0 * jnp.sqrt(cf.modulus_ratio(params, with_omega(cond, k * cond.v0), f))
    scale = k * cond.v0

    def d2(z):  # |D|^2 in units of (k^2 modulus0)^2, z = w / scale
        return jnp.abs(_dyn_stiffness(params, cond, f, z * scale)) ** 2 / (k**2 * cond.modulus0) ** 2

    g1 = jax.grad(d2)
    g2 = jax.grad(g1)

    def body(_, z):
        step = g1(z) / g2(z)
        return jnp.where(jnp.isfinite(step), z - jnp.clip(step, -0.05, 0.05), z)

    z = jax.lax.fori_loop(0, n_iter, body, w_start / scale)
    return z * scale


def drive_force(params: STZParams, cond: Condition, f) -> Array:
    """F(f) = (f / k) min_w |k^2 mu*(w) - rho w^2|, Pa/m (force per unit volume): the drive whose
    linear resonator has strain amplitude f at resonance (see module docstring)."""
    w_r = resonance_omega(params, cond, f)
    return amplitude(f) / wavenumber(cond) * jnp.abs(_dyn_stiffness(params, cond, f, w_r))


def linear_amplitude(params: STZParams, cond: Condition, f, omega, F=None) -> Array:
    """Analytic steady displacement amplitude of the linear resonator, F / |k^2 mu*(w) - rho w^2|, m."""
    F = drive_force(params, cond, f) if F is None else F
    return F / jnp.abs(_dyn_stiffness(params, cond, f, omega))


def constant_modulus_amplitude(omega, omega_r, q_inverse, peak) -> Array:
    """The resonator's displacement amplitude with a frequency-independent complex modulus mu'(1 - i Q^-1):
    peak Q^-1 / |1 - (w / w_r)^2 - i Q^-1| (w_r^2 = k^2 mu' / rho; the maximum, `peak`, is at w = w_r exactly).
    The sweep-fitting model of stzjax.extract: per sweep, w_r gives mu' (the softening) and Q^-1 the loss."""
    x2 = (jnp.asarray(omega) / omega_r) ** 2
    return peak * q_inverse / jnp.abs(1.0 - x2 - 1j * q_inverse)


def lorentzian_amplitude(omega, omega_r, q_inverse, peak) -> Array:
    """The Lorentzian approximation of a resonance peak, peak / sqrt(1 + (2 (w - w_r) / (w_r Q^-1))^2), full width at
    half power w_r Q^-1: the usual baseline for extracting a resonance frequency and Q from a sweep."""
    return peak / jnp.sqrt(1.0 + (2.0 * (jnp.asarray(omega) - omega_r) / (omega_r * q_inverse)) ** 2)


class ResonatorArgs(eqx.Module):
    el: object  # ElementArgs at the drive frequency
    r2: Array  # (2 pi w0 / w)^2
    Fn: Array


def resonator_vector_field(model: str):
    check_model_drive(model, "strain")

    def vf(t, y, args: ResonatorArgs):
        Q, V, u, G = y[0], y[1], y[2], y[3]
        c, s = jnp.cos(TWO_PI * t), jnp.sin(TWO_PI * t)
        el = args.el
        E = Q - G  # s / (modulus0 f)
        m = el.m_scale * u
        dm, h = stz_rates(model, el.x_hat * E, m, el.r0 * E)
        return jnp.stack([V, args.r2 * (args.Fn * c - E), el.a * dm / el.m_scale, el.a * el.K * h, Q * c, Q * s])

    return vf


class ResonatorState(eqx.Module):
    """Steady state of the driven resonator (all arrays; vmappable).

    amplitude: first-harmonic displacement amplitude q_hat, m. strain_amplitude: k q_hat.
    phase: phase lag of q behind the drive F cos(w t), rad (in [0, pi]: pi/2 at resonance).
    F: drive force per volume, Pa/m. omega: drive angular frequency, rad/s. f: drive level.
    n_steps, n_rejected, n_rhs, result: as SteadyState (0 ok; stzjax.results.Result)."""

    amplitude: Array
    strain_amplitude: Array
    phase: Array
    F: Array
    omega: Array
    f: Array
    n_steps: Array
    n_rejected: Array
    n_rhs: Array
    result: Array


def _linear_guess(params, cond_w, f, model, el, Fn, r):
    mun = cf.complex_modulus(params, cond_w, f) / cond_w.modulus0
    Qp = Fn / (mun - 1.0 / r**2)
    Ep = mun * Qp
    Gp = Qp - Ep
    lag = cond_w.alpha / (cond_w.alpha - 1j * cond_w.omega)
    mp = lag * el.x_hat * Ep
    m0 = compress_amplitude(mp) if model == "nonlinear" else jnp.real(mp)
    return jnp.stack([jnp.real(Qp), TWO_PI * jnp.imag(Qp), m0 / el.m_scale, jnp.real(Gp)])


def _resonator_impl(params, cond, f, omega, F, kind, config: SolverConfig):
    check_model_drive(kind, "strain")
    f = jnp.asarray(f, dtype=float)
    omega = jnp.asarray(omega, dtype=float)
    fa = amplitude(f)
    F = drive_force(params, cond, f) if F is None else jnp.asarray(F, dtype=float)
    k = wavenumber(cond)
    cond_w = with_omega(cond, omega)
    el = element_args(params, cond_w, f, kind)
    r = k * cond.v0 / omega
    Fn = F / (k * cond.modulus0 * fa)
    args = ResonatorArgs(el=el, r2=(TWO_PI * r) ** 2, Fn=Fn)
    vf = resonator_vector_field(kind)
    # The resonator's own solves always run in reverse mode (config.adjoint is not used here).
    config = resolve_config(config).replace(adjoint=dfx.RecursiveCheckpointAdjoint())
    if config.method == "shooting":
        guess = _linear_guess(params, cond_w, f, kind, el, Fn, r)
        out = shoot(vf, args, guess, N_AUX_RES, None, config)
        ic, is_ = 2.0 * out.y_half[N_DYN_RES], 2.0 * out.y_half[N_DYN_RES + 1]
    else:
        n_per = config.n_transient_periods
        if n_per is None:
            _, lo = cf.storage_loss(params, cond_w, f)
            n_per = jax.lax.stop_gradient(jnp.clip(jnp.ceil(30.0 / (jnp.pi * lo / cond.modulus0)), 10.0, 50_000.0))
        out = transient(vf, args, jnp.zeros(N_DYN_RES + N_AUX_RES), n_per, N_AUX_RES, None, config)
        ic, is_ = out.y_end[N_DYN_RES], out.y_end[N_DYN_RES + 1]
    q_amp = 2.0 * jnp.sqrt(ic**2 + is_**2)  # |Q~|, Q = Re(Q~ e^{-i w t})
    phase = jnp.arctan2(is_, ic)  # Q~ = 2 (Ic + i Is)
    code = out.code
    vals = jnp.stack([q_amp, phase])
    code = jnp.where((code == Result.OK) & ~jnp.all(jnp.isfinite(vals)), Result.NONFINITE, code)
    vals = jnp.where(code == Result.OK, vals, 0.0)
    steps, rej = out.stats[0], out.stats[1]
    return ResonatorState(
        amplitude=vals[0] * fa / k, strain_amplitude=vals[0] * fa, phase=vals[1], F=F, omega=omega, f=f,
        n_steps=steps, n_rejected=rej, n_rhs=steps * rhs_per_step(config.solver), result=code.astype(jnp.int32),
    )


def resonator_steady_state(params: STZParams, cond: Condition, f, omega, *, F=None, kind: str = "nonlinear",
                           config: SolverConfig | None = None, **options) -> ResonatorState:
    """Steady state of the resonator at drive level f (chi(f), F = drive_force(f) unless given) and
    drive angular frequency omega (rad/s). cond gives the pack (p, modulus0, alpha, rho, L);
    its omega is ignored. kind: the element's kind (element.KINDS). config / options: a stzjax.orbit.SolverConfig and field overrides (method
    "shooting" or "transient", solver, tolerances, ...). Scalar inputs; see resonance_curve for a sweep."""
    config = SolverConfig.from_options(config, **options)
    return compiled(_resonator_impl, kind=kind, config=config)(params, cond, f, omega, F)


def resonance_curve(params: STZParams, cond: Condition, f, omegas, *, kind: str = "nonlinear",
                    config: SolverConfig | None = None, **options) -> ResonatorState:
    """Frequency sweep at fixed drive f (Fig. 1(b)): ResonatorState with a leading axis over omegas
    (rad/s), vmapped. F = drive_force(params, cond, f) is held fixed along the sweep."""
    config = SolverConfig.from_options(config, **options)
    return compiled(_curve_impl, kind=kind, config=config)(params, cond, f, omegas)


def _curve_impl(params, cond, f, omegas, kind, config):
    F = drive_force(params, cond, f)
    one = lambda w: _resonator_impl(params, cond, f, w, F, kind, config)  # noqa: E731
    return jax.vmap(one)(jnp.asarray(omegas, dtype=float))


def sweep_omegas(params: STZParams, cond: Condition, n: int = 64, lo: float = 0.85, hi: float = 1.05) -> Array:
    """A drive-frequency grid around the unperturbed fundamental w0 = k v0: w0 * linspace(lo, hi, n)."""
    return wavenumber(cond) * cond.v0 * jnp.linspace(lo, hi, n)


# ----------------------------------------------------------------------------- Q^-1 as the resonance width
#: half_power_width samples the modulus at this many Chebyshev points across the resonance: the modulus is smooth
#: there (it changes on the scale of alpha, the half-power band spans ~ Q^-1 w), so a polynomial of degree
#: WIDTH_NODES - 1 through them is exact to ~ h^WIDTH_NODES (h: the band's relative half-width, ~ 2 Q^-1).
WIDTH_NODES = 5
#: The sampled band: w_c (1 + h [-1, 1]), h = WIDTH_WINDOW Q^-1 + |w_c / w - 1| (+ 1e-6); the half-power points lie ~ Q^-1 / 2
#: from the peak, so they sit at a quarter of the band.
WIDTH_WINDOW = 2.0
#: Newton iterations for the peak and for each half-power point (quadratic convergence from a start within ~Q^2).
WIDTH_NEWTON = 16


def width_nodes(cond: Condition, storage_ratio, q_inverse, n: int = WIDTH_NODES):
    """Where half_power_width needs the modulus: (omegas (n, ...), centre (...), h (...)), rad/s.

    storage_ratio = Re M / modulus0 and q_inverse = tan delta of the modulus at cond.omega (any shape, with cond's
    leaves). centre = k sqrt(modulus0 storage_ratio / rho), the resonance of that modulus; the nodes are
    centre (1 + h x_j) at the Chebyshev points x_j of [-1, 1]."""
    k = wavenumber(cond)
    centre = k * jnp.sqrt(cond.modulus0 * storage_ratio / cond.rho)
    # never narrower than 1e-6: a placeholder modulus (a failed solve: no loss, no softening) keeps finite nodes
    h = WIDTH_WINDOW * jnp.abs(q_inverse) + jnp.abs(centre / cond.omega - 1.0) + 1e-6
    x = jnp.cos(jnp.pi * (jnp.arange(n) + 0.5) / n)
    return centre * (1.0 + h * x.reshape((n,) + (1,) * jnp.ndim(centre))), centre, h


def _chebyshev_fit(values):
    """Coefficients (n, ...) of the polynomial through values (n, ...) at width_nodes' Chebyshev points."""
    n = values.shape[0]
    theta = jnp.pi * (jnp.arange(n) + 0.5) / n
    t = jnp.cos(jnp.arange(n)[:, None] * theta[None, :])  # T_k(x_j)
    c = (2.0 / n) * jnp.tensordot(t, values, axes=(1, 0))
    return c.at[0].multiply(0.5)


def _chebyshev_value(c, x):
    out, t_prev, t = c[0] * jnp.ones_like(x), jnp.ones_like(x), x
    for k in range(1, c.shape[0]):
        out = out + c[k] * t
        t_prev, t = t, 2.0 * x * t - t_prev
    return out


@jax.jit
def half_power_width(cond: Condition, centre, h, modulus) -> tuple[Array, Array, Array]:
    """Q^-1 as a resonance shows it: (q_inverse, omega_r, ok), each of centre's shape.

    modulus: (n, ...) complex M / modulus0 (Im < 0 for loss) at width_nodes(...)'s omegas. The single-mode
    resonator's amplitude is F / |k^2 M(w) - rho w^2|; omega_r is its peak and q_inverse = (w_+ - w_-) / omega_r,
    with w_-+ where the power falls to half the peak's. For a modulus independent of frequency this is
    tan delta to O(tan^3); with the dispersive STZ modulus the two differ (MODEL.md). ok: the peak is a
    maximum, both half-power points were found inside the sampled band, everything finite.
    Newton steps (WIDTH_NEWTON) on the polynomial through the samples; differentiable."""
    c = _chebyshev_fit(modulus)
    a = wavenumber(cond) ** 2 * cond.modulus0 / (cond.rho * centre**2)

    def g(x):  # |k^2 M - rho w^2|^2 / (rho centre^2)^2 at w = centre (1 + h x)
        d = a * _chebyshev_value(c, x) - (1.0 + h * x) ** 2
        return jnp.real(d) ** 2 + jnp.imag(d) ** 2

    def d1(x):
        return jax.jvp(g, (x,), (jnp.ones_like(x),))[1]

    def d2(x):
        return jax.jvp(d1, (x,), (jnp.ones_like(x),))[1]

    def newton(fn, dfn, x0):
        def body(_, x):
            step = fn(x) / dfn(x)
            return jnp.where(jnp.isfinite(step), x - jnp.clip(step, -0.25, 0.25), x)

        return jax.lax.fori_loop(0, WIDTH_NEWTON, body, x0)

    m0 = _chebyshev_value(c, jnp.zeros_like(centre))
    x_r = newton(d1, d2, (jnp.sqrt(a * jnp.real(m0)) - 1.0) / h)
    g_r = g(x_r)
    m_r = _chebyshev_value(c, x_r)
    half = -jnp.imag(m_r) / jnp.real(m_r) / (2.0 * h)  # tan delta / 2 at the peak, in units of the band
    x_lo = newton(lambda x: g(x) - 2.0 * g_r, d1, x_r - half)
    x_hi = newton(lambda x: g(x) - 2.0 * g_r, d1, x_r + half)
    q = h * (x_hi - x_lo) / (1.0 + h * x_r)
    residual = jnp.maximum(jnp.abs(g(x_lo) - 2.0 * g_r), jnp.abs(g(x_hi) - 2.0 * g_r))
    ok = (jnp.isfinite(q) & (d2(x_r) > 0) & (x_lo < x_r) & (x_r < x_hi) & (x_lo >= -1.5) & (x_hi <= 1.5)
          & (residual <= 1e-8 * g_r))
    return jnp.where(ok, q, 0.0), centre * (1.0 + h * x_r), ok


__all__ = [
    "WIDTH_NODES", "ResonatorState", "constant_modulus_amplitude", "drive_force", "half_power_width", "linear_amplitude",
    "lorentzian_amplitude", "resonance_curve", "resonance_omega", "resonator_steady_state", "sweep_omegas",
    "wavenumber", "width_nodes",
]
