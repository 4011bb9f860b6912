"""Vector fields of one driven STZ material element (MODEL.md section 2), nondimensional.

Physics is written once here; `solve.py` integrates it, `resonator.py` uses the element as the
spring of a single-mode resonator.

Units and scalings (all chosen so that every state is O(1) and the error control is meaningful):

- time: tau = w t / (2 pi), so one drive period is tau in [0, 1);
- drive amplitude: the element stress scale is s_hat = modulus0 * f (closed_form.stress_amplitude);
  the strain-driven element uses gamma_hat = f (so modulus0 * gamma_hat = s_hat, the same x_hat);
- sigma = s / s_hat (stress-driven: sigma = sin(2 pi tau) is prescribed; strain-driven: a state);
- g = gpl / f (plastic strain in units of the drive amplitude; O(kappa));
- u = m / m_scale with m_scale ~ the linear amplitude of m (capped near 1 in the nonlinear model).

With a = 2 pi alpha / w (STZ events per drive period), x = x_hat * sigma, x_hat = Omega s_hat / chi,
K = c_k eps0 exp(-1/chi) / f (= kappa / x_hat), r0 = s_hat / s0:

nonlinear: dm/dtau = a (sinh x - m cosh x)(1 - m r0 sigma),  dg/dtau = a K (sinh x - m cosh x)
linear:    dm/dtau = a (x - m),                               dg/dtau = a K (x - m)
strain drive (gamma = f sin 2 pi tau):  dsigma/dtau = 2 pi cos(2 pi tau) - dg/dtau.

State layouts (the first `n_dyn` entries are the dynamic states; the rest start at 0 each period):
  stress: y = [u, g, Qc, Qs]            n_dyn = 1, m at index 0
  strain: y = [sigma, u, g, Qc, Qs]     n_dyn = 2, m at index 1
Qc = int dg/dtau cos(2 pi tau) dtau and Qs = int dg/dtau sin(2 pi tau) dtau are the first-harmonic
projections of the plastic-strain rate, integrated as ODE states (exact to solver tolerance);
`harmonics.py` turns them into moduli.

Every vector field is odd under (tau -> tau + 1/2, y -> -y), so the periodic steady state satisfies
y(tau + 1/2) = -y(tau) (used by the half-period shooting in solve.py).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from . import closed_form as cf
from .choices import check_choice
from .params import Condition, STZParams

#: The element's kinds: its full vector field or the linearized one (a word apart from stzjax.choices.MODELS, the
#: forward models; the solvers' `model=` keyword takes one of these).
KINDS = ("nonlinear", "linear")
DRIVES = ("stress", "strain")
TWO_PI = 2.0 * math.pi

#: |x| is clipped to this inside the vector field. Physical x is < ~10; the clip only guards
#: rejected trial stages (and their gradients) against overflow of sinh/cosh.
X_CLIP = 50.0

#: Smallest drive amplitude used for the *amplitude scaling* of the states (chi still uses f).
#: The linear response is amplitude independent, so f = 0 is evaluated as its f -> 0 limit.
F_FLOOR = 1e-30

N_DYN = {"stress": 1, "strain": 2}
M_INDEX = {"stress": 0, "strain": 1}
N_AUX = 3  # g, Qc, Qs


def check_model_drive(model: str, drive: str) -> None:
    check_choice("element kind", model, KINDS)
    check_choice("drive", drive, DRIVES)


class ElementArgs(eqx.Module):
    """Nondimensional coefficients of one element at one (params, cond, f); all scalar arrays.

    a: 2 pi alpha / w.  x_hat: Omega s_hat / chi.  K: c_k eps0 exp(-1/chi) / f (= kappa / x_hat).
    r0: s_hat / s0.  m_scale: scale of m used for the state u = m / m_scale (gradient-stopped;
    it changes only the error control, never the solution).
    """

    a: Array
    x_hat: Array
    K: Array
    r0: Array
    m_scale: Array


def amplitude(f) -> Array:
    """f floored at F_FLOOR (only for the amplitude scalings)."""
    f = jnp.asarray(f, dtype=float)
    return jnp.maximum(f, F_FLOOR)


def saturated_scale(m_lin):
    """m_lin / sqrt(1 + m_lin^2): the scale of the nonlinear m (|m| <= 1) for a linear amplitude m_lin."""
    return m_lin / jnp.sqrt(1.0 + m_lin**2)


def compress_amplitude(m_ph):
    """Re(m_ph) with the amplitude |m_ph| compressed to tanh|m_ph| (a nonlinear Newton start, |m| <= 1)."""
    amp = jnp.abs(m_ph)
    return jnp.real(m_ph) * jnp.where(amp > 1e-8, jnp.tanh(amp) / jnp.maximum(amp, 1e-8), 1.0)


def element_args(params: STZParams, cond: Condition, f, model: str = "nonlinear") -> ElementArgs:
    """Coefficients of the nondimensional element at drive f (chi = closed_form.chi(f), fixed)."""
    fa = amplitude(f)
    chi = cf.chi(params, cond, f)
    c_k, _ = cf.wave_factors(cond)
    s_hat = cf.stress_amplitude(cond, fa)
    x_hat = cf.omega_stz(params, cond) * s_hat / chi
    K = c_k * params.eps0 * jnp.exp(-1.0 / chi) / fa
    s0 = params.s0_over_p * cond.p
    a = TWO_PI * cond.alpha / cond.omega
    m_lin = x_hat * cond.alpha / jnp.sqrt(cond.alpha**2 + cond.omega**2)
    m_scale = m_lin if model == "linear" else saturated_scale(m_lin)
    return ElementArgs(a=a, x_hat=x_hat, K=K, r0=s_hat / s0, m_scale=jax.lax.stop_gradient(m_scale))


def stz_rates(model: str, x, m, s_over_s0):
    """(dm/dt, h) / alpha: h = sinh x - m cosh x (nonlinear) or x - m (linear), and
    dm/dt / alpha = h (1 - m s / s0) (nonlinear) or h (linear). dgpl/dt = c_k alpha eps0 e^{-1/chi} h.

    x is clipped to |x| <= X_CLIP and cosh(x)(tanh x - m) is evaluated as sinh x - m cosh x,
    so that no trial stage can produce inf - inf or 0 * inf.
    """
    if model == "linear":
        h = x - m
        return h, h
    xc = jnp.clip(x, -X_CLIP, X_CLIP)
    # sinh and cosh from one expm1 (accurate at small x; one transcendental instead of two)
    em1 = jnp.expm1(xc)
    inv = 1.0 / (1.0 + em1)  # exp(-x)
    sh = 0.5 * em1 * (1.0 + inv)
    h = sh - m * (sh + inv)
    return h * (1.0 - m * s_over_s0), h


def vector_field(model: str, drive: str):
    """The nondimensional vector field f(tau, y, args: ElementArgs) for the state layout above."""
    check_model_drive(model, drive)

    if drive == "stress":

        def vf(t, y, args: ElementArgs):
            u = y[0]
            c, s = jnp.cos(TWO_PI * t), jnp.sin(TWO_PI * t)
            m = args.m_scale * u
            dm, h = stz_rates(model, args.x_hat * s, m, args.r0 * s)
            dg = args.a * args.K * h
            return jnp.stack([args.a * dm / args.m_scale, dg, dg * c, dg * s])

    else:

        def vf(t, y, args: ElementArgs):
            sig, u = y[0], y[1]
            c, s = jnp.cos(TWO_PI * t), jnp.sin(TWO_PI * t)
            m = args.m_scale * u
            dm, h = stz_rates(model, args.x_hat * sig, m, args.r0 * sig)
            dg = args.a * args.K * h
            return jnp.stack([TWO_PI * c - dg, args.a * dm / args.m_scale, dg, dg * c, dg * s])

    return vf


def _psi(m, c):
    """Psi(m, c) = -m - log(1 - m c) / c and dPsi/dc, for the by-parts projections of the deviation
    form (dPsi/dm = m c / (1 - m c)). A series where |m c| < 1e-3 (the closed expressions cancel)."""
    mc = m * c
    small = jnp.abs(mc) < 1e-3
    cs = jnp.where(small, 1.0, c)
    log1m = jnp.log1p(-jnp.where(small, 0.0, mc))
    psi = jnp.where(small, m * mc * (0.5 + mc / 3.0 + mc**2 / 4.0 + mc**3 / 5.0), -m - log1m / cs)
    dpsi = jnp.where(small, m * m * (0.5 + 2.0 * mc / 3.0 + 0.75 * mc**2 + 0.8 * mc**3),
                     log1m / cs**2 + m / (cs * (1.0 - jnp.where(small, 0.0, mc))))
    return psi, dpsi


def deviation_vector_field():
    """Stress-driven nonlinear element in deviation form: the form that stays accurate when the element
    is stiff (alpha cosh(x_hat) / w >> 1), used to tabulate its steady state (element_table.py).

    State y = [d, Pc, Ps], d = (tanh x - m) / m_scale: the lag of m behind its quasi-static value.
    In the standard form h = sinh x - m cosh x is a difference of two numbers of size cosh x, so the
    rounding of m is amplified a cosh(x) times in dm/dtau: past stiffness ~1e6 no step size meets
    rtol 1e-10 (Kvaerno5 reaches max_steps). Here h = cosh(x) tanh-deviation is a product, never a
    difference. Pc, Ps are the projections I_c = int_0^1 a h cos(2 pi tau) dtau and I_s (sin), i.e.
    Qc, Qs of vector_field at K = 1, rewritten by parts so that a h (large times small) never appears:
    with c = r0 sigma, a h = m' / (1 - m c) = (m + Psi)' - Psi_c c', Psi_m = m c / (1 - m c), so
      I_c = 2 pi int (m + Psi) sin - 2 pi r0 int Psi_c cos^2,
      I_s = -2 pi int (m + Psi) cos - 2 pi r0 int Psi_c cos sin    (periodic m: boundary terms vanish).
    Odd under (tau + 1/2, y -> -y) like vector_field, so stzjax.orbit.shoot applies; m / m_scale is
    deviation_m(t, y, args).
    """

    def vf(t, y, args: ElementArgs):
        c, s = jnp.cos(TWO_PI * t), jnp.sin(TWO_PI * t)
        x = jnp.clip(args.x_hat * s, -X_CLIP, X_CLIP)
        th, ch = jnp.tanh(x), jnp.cosh(x)
        d = args.m_scale * y[0]
        m = th - d
        cc = args.r0 * s
        dm = args.a * ch * d * (1.0 - m * cc)
        dtanh = TWO_PI * args.x_hat * c / ch**2
        psi, dpsi = _psi(m, cc)
        pc = TWO_PI * ((m + psi) * s - args.r0 * dpsi * c * c)
        ps = -TWO_PI * ((m + psi) * c + args.r0 * dpsi * c * s)
        return jnp.stack([(dtanh - dm) / args.m_scale, pc, ps])

    return vf


def deviation_m(t, y, args: ElementArgs):
    """m / m_scale from the deviation-form state (the observable whose maximum is m_hat / m_scale)."""
    x = jnp.clip(args.x_hat * jnp.sin(TWO_PI * t), -X_CLIP, X_CLIP)
    return jnp.tanh(x) / args.m_scale - y[0]


def strain_deviation_vector_field():
    """Strain-driven nonlinear element in deviation form (gamma = f sin(2 pi tau) prescribed): the form that stays
    accurate where the element is stiff (alpha cosh(x_hat) / w >> 1; the standard strain-driven form reaches
    max_steps past stiffness ~2e4, as the stress-driven standard form does past ~1e6).

    State y = [sigma, d, g, Qc, Qs]: sigma = s / s_hat and the auxiliary quadratures of vector_field("nonlinear",
    "strain"), with u replaced by the lag d = (tanh x - m) / m_scale, x = x_hat sigma. h = sinh x - m cosh x =
    m_scale d cosh x is then a product, never a difference of two numbers of size cosh x:
      dsigma/dtau = 2 pi cos(2 pi tau) - dg,      dg = a K h,
      dd/dtau = (x_hat sech^2(x) dsigma/dtau - dm/dtau) / m_scale,      dm/dtau = a h (1 - m r0 sigma).
    Odd under (tau + 1/2, y -> -y) like vector_field, so stzjax.orbit.shoot applies; m / m_scale is
    strain_deviation_m(t, y, args)."""

    def vf(t, y, args: ElementArgs):
        c = jnp.cos(TWO_PI * t)
        sig = y[0]
        x = jnp.clip(args.x_hat * sig, -X_CLIP, X_CLIP)
        th, ch = jnp.tanh(x), jnp.cosh(x)
        d = args.m_scale * y[1]
        m = th - d
        h = ch * d
        dg = args.a * args.K * h
        dsig = TWO_PI * c - dg
        dm = args.a * h * (1.0 - m * args.r0 * sig)
        dd = (args.x_hat * dsig / ch**2 - dm) / args.m_scale
        return jnp.stack([dsig, dd, dg, dg * c, dg * jnp.sin(TWO_PI * t)])

    return vf


def strain_deviation_m(t, y, args: ElementArgs):
    """m / m_scale from the strain-driven deviation-form state."""
    x = jnp.clip(args.x_hat * y[0], -X_CLIP, X_CLIP)
    return jnp.tanh(x) / args.m_scale - y[1]


def linear_phasors(params: STZParams, cond: Condition, f):
    """Complex amplitudes (e^{-i w t} convention) of the linear steady state at unit drive phasor i
    (i.e. drive sin(w t)): returns (sigma_stress, sigma_strain, m_stress, m_strain) where
    sigma_* = s / s_hat and m_* = m phasors for stress drive (sigma = i) and strain drive
    (gamma / f = i). Closed form (closed_form.complex_modulus); used for initial guesses and tests."""
    mu = cf.complex_modulus(params, cond, f) / cond.modulus0
    x_hat = cf.x_hat(params, cond, amplitude(f), drive="stress")  # the stress-driven phasors' scale
    lag = cond.alpha / (cond.alpha - 1j * cond.omega)
    sig_stress = 1j
    sig_strain = 1j * mu
    return sig_stress, sig_strain, lag * x_hat * sig_stress, lag * x_hat * sig_strain


def initial_guess(params: STZParams, cond: Condition, f, model: str, drive: str, args: ElementArgs) -> Array:
    """Dynamic state at tau = 0 of the linear steady state (closed form), in scaled units.

    For the nonlinear model the m amplitude is compressed to tanh(|m|) (|m| <= 1). This is only
    the Newton starting point of the shooting solve."""
    _, sig_strain, m_stress, m_strain = linear_phasors(params, cond, f)
    m_ph = m_stress if drive == "stress" else m_strain
    m0 = compress_amplitude(m_ph) if model == "nonlinear" else jnp.real(m_ph)
    u0 = m0 / args.m_scale
    if drive == "stress":
        return jnp.stack([u0])
    return jnp.stack([jnp.real(sig_strain), u0])


def stiffness_ratio(params: STZParams, cond: Condition, f) -> Array:
    """alpha cosh(x_hat) / w: the stiffest relaxation rate of m per radian of drive.

    Explicit solvers (Tsit5) are efficient below ~100; above ~1e3 use default_solver("stiff")."""
    # at the stress modulus0 f: the larger of the two conventions' amplitudes (|mu*| <= modulus0), so the solver
    # chosen from it is never too weak for either drive
    xh = jnp.minimum(cf.x_hat(params, cond, f, drive="stress"), X_CLIP)
    return cond.alpha * jnp.cosh(xh) / cond.omega


__all__ = [
    "DRIVES", "ElementArgs", "KINDS", "amplitude", "deviation_vector_field", "element_args", "initial_guess",
    "linear_phasors", "stiffness_ratio", "strain_deviation_m", "strain_deviation_vector_field", "stz_rates",
    "vector_field",
]
