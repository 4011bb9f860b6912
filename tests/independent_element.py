"""An independent numpy/scipy reference for the stress-driven nonlinear element's periodic steady state,
written from the model card (/work/shared/MODEL.md sections 2-3) alone: no stzjax solver, vector field or
coefficient function is used here (stzjax supplies only parameter VALUES, read off STZParams / Condition).

Equations (MODEL.md section 2), in the drive phase theta = w t (one period is [0, 2 pi]):
  s = s_hat sin(theta),  s_hat = modulus0 f,  x = Omega s / chi = x_hat sin(theta),  Omega = eps0 / (epsZ p),
  chi = chi0 + chi1 tanh((p0 / p)^(1/6) f / c_f)                          (Eq. 10; c_f = 1 for S, sqrt 3 for P),
  dm/dtheta = (alpha / w) h (1 - m s / s0),   h = sinh x - m cosh x          (Eq. 4; s0 = s0_over_p p),
  dG/dtheta = (alpha / w) K h,   G = gpl / f,   K = c_k eps0 exp(-1/chi) / f  (Eq. 5; c_k = 2 for S, sqrt 3 for P).
The state is the original one, [m, G] (no deviation variable, no rescaling of m), plus quadratures.

Observables (the definitions stzjax's SteadyState and element_table use; MODEL.md section 3):
strain gamma = s / modulus0 + gpl, so gamma / f = sin(theta) + G and its first harmonic is
  gamma / f = (modulus0 J') sin(theta) - (modulus0 J'') cos(theta)  (e^{-i w t}: the strain lags, J'' > 0), with
  modulus0 J' = 1 + (1/pi) int_0^2pi G sin,   modulus0 J'' = -(1/pi) int_0^2pi G cos,
  modulus_ratio = 1 / (modulus0 J'),  tan_delta = J'' / J',  softening = modulus_ratio / modulus_ratio(f -> 0) - 1
  (modulus_ratio(f -> 0) the closed form (alpha^2 + w^2) / (alpha beta0 + w^2), beta0 = alpha (1 + kappa(chi0))),
  m_hat = (max m - min m) / 2 over the period.
The loss is also computed a second way, without G: since dG/dtheta = K (dm/dtheta) / (1 - m c), c = r0 sin(theta),
r0 = s_hat / s0 (Eqs. 4 and 5 share h), integration by parts over the period gives
  int G cos = -int G' sin = -K int sin m' / (1 - m c) = K int m cos / (1 - m c)
(d/dtheta[-log(1 - m c) / r0] = (sin m' + m cos) / (1 - m c) integrates to 0). Both are kept: the direct one is the
reference (accuracy below); the by-parts one is a cross-check that is weaker where
the element is quasi-static (there m = tanh x + a lag of relative size ~w / alpha, and the loss is that lag's
share of an O(1) integrand, so m's own integration error is amplified ~alpha / w: 4e-7 relative at 6e9).

Periodic steady state: periods of m alone are integrated until the state repeats, each new start m(0) a secant
step on F(m0) = m(2 pi; m0) - m0 (the first period, from m0 = 0, at a loose rtol 1e-8, only supplies a start; where
the element is stiff the period map is constant to rounding and one accurate period ends the search). No
half-period symmetry is assumed: every integral runs over the full period. Integrator: scipy.integrate.solve_ivp,
BDF with the analytic Jacobian (rtol REF_RTOL; rtol 1e-13 fails at some points of the domain: "required step size
is less than spacing between numbers"). Radau (analytic Jacobian) was tried first: fine to stiffness 1e7 (2,300-6,900
steps a period at rtol 1e-10..1e-12), but at the table's corner (stiffness 6e9) one period took 43,000 steps, 1.1e6 evaluations, 3.4e5 LU
factorizations and 30 s (its Newton iterations keep failing: h = sinh x - m cosh x is rounding there); BDF takes
2,000-3,500 steps and 0.2-0.5 s a period at every point tested.
Measured offline against tests/test_stiff_element.py's Fourier-collocation solution (a different method on a
different form of the equations), at REF_RTOL, at 4 points (alpha/w = 1e-2 ... 1e4, stiffness 6e3 ... 6e9): J' - 1 <= 2e-11 relative,
m_hat <= 2e-14, the direct loss <= 8e-11 at stiffness <= 1e5, 5e-10 at 1e7, 5e-8 at 6e9.
m's extrema are located on the dense output of the converged period (scipy minimize_scalar), and the final
integration of the period with the quadratures steps exactly onto them (a vertex: the value's error is second
order in the time's).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

TWO_PI = 2.0 * math.pi
SQRT3 = math.sqrt(3.0)
#: relative tolerance of every integration (atol: REF_RTOL times 1e-3 of each component's scale)
REF_RTOL = 1e-12
METHOD = "BDF"


# ----------------------------------------------------------------------------- coefficients (MODEL.md 2, 3)
@dataclass(frozen=True)
class Coefficients:
    """Nondimensional numbers of one element at (params, cond, f) and the closed-form pieces the observables need."""

    alpha_over_w: float
    x_hat: float
    r0: float
    K: float
    kappa_f: float  # kappa at chi(f)
    kappa_0: float  # kappa at chi(0) = chi0
    stiffness: float  # alpha cosh(x_hat) / w

    @property
    def r(self):
        """alpha^2 / (alpha^2 + w^2)."""
        return self.alpha_over_w**2 / (1.0 + self.alpha_over_w**2)

    @property
    def m_lin(self):
        """Linear amplitude of m, alpha Omega s_hat / (chi sqrt(alpha^2 + w^2))."""
        return self.x_hat * self.alpha_over_w / math.sqrt(1.0 + self.alpha_over_w**2)


def _f(v) -> float:
    return float(np.asarray(v))


def coefficients(params, cond, f: float) -> Coefficients:
    """From the values of an stzjax STZParams and a scalar Condition (SI units) and the drive f, by MODEL.md."""
    is_p = _f(cond.is_p) > 0.5
    p, mod0, w, alpha = _f(cond.p), _f(cond.modulus0), _f(cond.omega), _f(cond.alpha)
    eps0, epsZ = _f(params.eps0), _f(params.epsZ)
    c_k, c_f = (SQRT3, SQRT3) if is_p else (2.0, 1.0)
    chi0 = _f(params.chi0)
    chi1 = _f(params.chi1_P) if is_p else _f(params.chi1_S)
    chi = chi0 + chi1 * math.tanh((10.0 ** _f(params.log10_p0) / p) ** (1.0 / 6.0) * f / c_f)
    omega_stz = eps0 / (epsZ * p)
    s_hat = mod0 * f
    x_hat = omega_stz * s_hat / chi
    kappa = lambda ch: c_k * mod0 * eps0 * omega_stz * math.exp(-1.0 / ch) / ch  # noqa: E731
    return Coefficients(alpha_over_w=alpha / w, x_hat=x_hat, r0=s_hat / (_f(params.s0_over_p) * p),
                        K=c_k * eps0 * math.exp(-1.0 / chi) / f, kappa_f=kappa(chi), kappa_0=kappa(chi0),
                        stiffness=alpha / w * math.cosh(min(x_hat, 700.0)))


# ----------------------------------------------------------------------------- the element (K = 1)
class Element:
    """Vector field and Jacobian of [m, G, int G sin, int G cos, int m cos / (1 - m c)] at K = 1."""

    def __init__(self, aw: float, x_hat: float, r0: float):
        self.aw, self.x_hat, self.r0 = aw, x_hat, r0

    def m_rhs(self, th, y):
        m = y[0]
        s = math.sin(th)
        x = self.x_hat * s
        h = math.sinh(x) - m * math.cosh(x)
        return [self.aw * h * (1.0 - m * self.r0 * s)]

    def m_jac(self, th, y):
        m = y[0]
        s = math.sin(th)
        x = self.x_hat * s
        ch = math.cosh(x)
        h = math.sinh(x) - m * ch
        c = self.r0 * s
        return [[self.aw * (-ch * (1.0 - m * c) - h * c)]]

    def rhs(self, th, y):
        m, G = y[0], y[1]
        s, co = math.sin(th), math.cos(th)
        x = self.x_hat * s
        h = math.sinh(x) - m * math.cosh(x)
        c = self.r0 * s
        return [self.aw * h * (1.0 - m * c), self.aw * h, G * s, G * co, m * co / (1.0 - m * c)]

    def jac(self, th, y):
        m = y[0]
        s, co = math.sin(th), math.cos(th)
        x = self.x_hat * s
        ch = math.cosh(x)
        h = math.sinh(x) - m * ch
        c = self.r0 * s
        J = np.zeros((5, 5))
        J[0, 0] = self.aw * (-ch * (1.0 - m * c) - h * c)
        J[1, 0] = -self.aw * ch
        J[2, 1], J[3, 1] = s, co
        J[4, 0] = co / (1.0 - m * c) ** 2
        return J


def extremum_time(sol, sign: float) -> float:
    """Time of the maximum (sign +1) or minimum (-1) of m on a solve_ivp solution with dense output: the best
    step end, refined on the dense output in the bracket of its two neighbouring steps (scipy minimize_scalar).
    Where the element is stiff m = tanh x to rounding near its extremum, a plateau: any point of it will do."""
    t, m = sol.t, sign * sol.y[0]
    j = int(np.argmax(m))
    lo, hi = t[max(j - 1, 0)], t[min(j + 1, t.size - 1)]
    res = minimize_scalar(lambda tt: -sign * float(sol.sol(tt)[0]), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-10})
    return float(res.x) if -res.fun >= m[j] else float(t[j])


@functools.cache
def periodic_orbit(aw: float, x_hat: float, r0: float, rtol: float = REF_RTOL) -> dict:
    """Periodic steady state at K = 1: m0, int G sin, int G cos, int m cos / (1 - m c), m_hat, and the work (steps
    of the final period, n_periods: accurate periods of m integrated to find m0, besides the loose first one)."""
    el = Element(aw, x_hat, r0)
    m_scale = min(1.0, x_hat * aw / math.sqrt(1.0 + aw**2))  # the size of m (atol scale)
    periods = {}  # m0 -> the scalar solution over one period from m(0) = m0 (dense output)

    def period(m0: float, tol: float = rtol):
        if tol == rtol and m0 in periods:
            return periods[m0]
        sol = solve_ivp(el.m_rhs, (0.0, TWO_PI), [m0], method=METHOD, jac=el.m_jac, rtol=tol,
                        atol=1e-3 * tol * m_scale, dense_output=tol == rtol)
        assert sol.success, sol.message
        if tol == rtol:
            periods[m0] = sol
        return sol

    # Periods are integrated until the state repeats, each new start a secant step on F(m0) = m(2 pi; m0) - m0
    # (F' = P' - 1 in (-1, 0): the period map P contracts). The first period, from m0 = 0, at a loose tolerance:
    # it only supplies the start. Stiff, P is constant to rounding: one accurate period, F ~ 1e-12, ends it.
    m_prev = 0.0
    m_cur = float(period(0.0, 1e-8).y[0, -1])
    f_prev = m_cur - m_prev
    for _ in range(50):
        f_cur = float(period(m_cur).y[0, -1]) - m_cur
        step = -f_cur * (m_cur - m_prev) / (f_cur - f_prev) if f_cur != f_prev else -f_cur
        m_prev, f_prev, m_cur = m_cur, f_cur, m_cur + step
        if abs(step) <= 10 * rtol * m_scale:
            break
    else:
        raise AssertionError(f"no periodic orbit at alpha/w={aw}, x_hat={x_hat}, r0={r0}: last step {step}")
    m0 = m_cur
    # the converged orbit with the quadratures: m's extrema located on the last accurate period (its start within
    # the last secant step, <= 10 rtol m_scale, of m0), then the period from m0 segment by segment,
    # stepping exactly onto them
    scale = [m_scale, m_scale, m_scale, m_scale, m_scale]  # G ~ K m (K = 1), so its integrals are ~ m too
    atol = [1e-3 * rtol * v for v in scale]
    y0 = [m0, 0.0, 0.0, 0.0, 0.0]
    sol = periods[m_prev]
    t_top, t_bot = extremum_time(sol, +1.0), extremum_time(sol, -1.0)
    knots = sorted([t_top, t_bot])
    y, vals, steps = np.asarray(y0, float), {}, 0
    for a, b in zip([0.0, *knots], [*knots, TWO_PI]):
        seg = solve_ivp(el.rhs, (a, b), y, method=METHOD, jac=el.jac, rtol=rtol, atol=atol)
        assert seg.success, seg.message
        y, steps = seg.y[:, -1], steps + seg.t.size - 1
        vals[b] = float(y[0])
    m_hat = 0.5 * (vals[t_top] - vals[t_bot])
    return {"m0": m0, "periodic": abs(float(y[0]) - m0), "int_G_sin": float(y[2]), "int_G_cos": float(y[3]),
            "int_m_cos": float(y[4]), "m_hat": m_hat, "steps": steps, "n_periods": len(periods)}


def orbit_args(co: Coefficients) -> tuple:
    """The arguments of periodic_orbit for the element co: (alpha / w, x_hat, r0)."""
    return co.alpha_over_w, co.x_hat, co.r0


def observables(co: Coefficients, orb: dict | None = None) -> dict:
    """stzjax's observables (SteadyState / TableSteadyState fields) and the table's log-ratios L_c, L_s, L_m, from
    the orbit orb = periodic_orbit(*orbit_args(co)) (solved here if not given)."""
    orb = periodic_orbit(*orbit_args(co)) if orb is None else orb
    jp_minus_1 = co.K * orb["int_G_sin"] / math.pi
    jpp = -co.K * orb["int_G_cos"] / math.pi
    jpp_by_parts = -co.K * orb["int_m_cos"] / math.pi  # the same, by parts (module docstring)
    jp = 1.0 + jp_minus_1
    ratio = 1.0 / jp
    r = co.r
    # modulus_ratio(f -> 0) = 1 / (1 + kappa_0 r), so softening = (1 + kappa_0 r) / jp - 1, written without 1 - 1
    lag = co.alpha_over_w / (1.0 + co.alpha_over_w**2)  # alpha w / (alpha^2 + w^2)
    m_scale = co.m_lin / math.sqrt(1.0 + co.m_lin**2)
    return {
        "modulus_ratio": ratio, "one_minus_ratio": jp_minus_1 / jp, "softening": (co.kappa_0 * r - jp_minus_1) / jp,
        "tan_delta": jpp / jp, "tan_delta_by_parts": jpp_by_parts / jp, "m_hat": orb["m_hat"],
        "L_c": math.log(jp_minus_1 / (co.kappa_f * r)), "L_s": math.log(jpp / (co.kappa_f * lag)),
        "L_m": math.log(orb["m_hat"] / m_scale), "orbit": orb,
    }
