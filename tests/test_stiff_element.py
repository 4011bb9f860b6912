"""Independent numpy/scipy check of the stress-driven nonlinear element in the stiff regime
(stiffness alpha cosh(x_hat) / w from ~1e4 to ~1e10): the direct solve stzjax.solve.steady_state and the
table stzjax.element_table.steady_state against a reference written here from MODEL.md section 2 alone.

The reference
-------------
Time tau = w t / (2 pi) (one drive period is [0, 1)), s = s_hat sin(2 pi tau), x = x_hat sin(2 pi tau),
a = 2 pi alpha / w, r0 = s_hat / s0, c = r0 sin(2 pi tau). MODEL.md Eq. 4 and 5:
  dm/dtau = a h (1 - m c),   dg/dtau = a K h,   h = sinh x - m cosh x,   g = gpl / f,  K = c_k eps0 e^{-1/chi} / f.
Stiff, m sits within ~1 / (a cosh x) of tanh x and h = sinh x - m cosh x is the difference of two numbers of
size cosh x. Here the unknown is the lag itself, scaled by the relaxation rate,
  q = a cosh(x) (tanh x - m) = a h      (a product: never a difference of large numbers),
  dq/dtau = [tanh(x) x' - a cosh(x) (1 - tanh(x) c)] q - c q^2 + a x' / cosh x,   x' = 2 pi x_hat cos(2 pi tau)
(a Riccati equation; m = tanh x - q / (a cosh x) is recovered as a product as well). The periodic steady
state is antiperiodic, q(tau + 1/2) = -q(tau). It is solved as a periodic boundary-value problem by Fourier
collocation on the half period (odd harmonics only: the antiperiodic spectral differentiation matrix; Newton /
chord iterations with scipy.linalg LU), started from the exact collocation solution at r0 = 0 (where the equation
is linear).
The solution is analytic in a strip (sech x has poles at x = i pi / 2, a tau offset ~1 / (4 x_hat)), so the
collocation converges exponentially: 160 points per half period give ~13 digits up to x_hat = 14 (checked
against 128 and, offline, 512 points). This is the primary reference because it is fast (~0.01-0.1 s per point) where a
time integration is not: scipy Radau at rtol 1e-11 takes 3-50 s per point at these stiffnesses (1e3-1e4 steps
per half period at Python's per-step cost, times the shooting iterations).
Second, independent method (test_reference_radau_cross_check): half-period shooting, scipy solve_ivp Radau
(analytic Jacobian) on the same q equation with its variational equation, one Newton step from the
collocation's q(0): the periodic orbit, its projections and m_hat must agree.
Projections, with dg/dtau = K q:
  Qc = K int_0^1 q cos(2 pi tau) dtau,
  Qs = K int_0^1 q sin(2 pi tau) dtau = 2 pi K int_0^1 (tanh x - m) cos(2 pi tau) / ((1 - m c)(1 - tanh(x) c)) dtau
(the second form by parts, using a h = m' / (1 - m c) and that int G(sin 2 pi tau) cos 2 pi tau dtau = 0; it has no
cancellation when the loss is ~w / alpha small: both forms are computed and must agree). Integrands are periodic
and analytic, so the trapezoidal rule on the collocation grid is spectrally accurate.
m_hat = max m (= -min m by the antiperiodicity), maximized (scipy minimize_scalar) on m = tanh x - q / (a cosh x)
with q's trigonometric interpolant; m' = 0 where q = 0, so the maximum is a vertex where m = tanh x.
Observables (harmonics.py's definitions, e^{-i w t}): modulus0 J' = 1 + Qc / pi, modulus0 J'' = Qs / pi,
modulus_ratio = 1 / (modulus0 J'), loss = J'' / (J'^2 + J''^2) (units of modulus0), m_hat = (max m - min m) / 2.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import lu_factor, lu_solve
from scipy.optimize import minimize_scalar

from stzjax import element, element_table
from stzjax.params import Condition, STZParams, make_condition
from stzjax.results import describe_result
from stzjax.solve import steady_state

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_stiff_element")

TWO_PI = 2.0 * math.pi
SQRT3 = math.sqrt(3.0)

#: collocation points per half period: the reference, and the coarser grid it is checked against
#: (160 vs 512 points: <= 1.4e-13 relative on every output at every point below; 128 vs 512: <= 8e-11).
#: Both stay below the size where OpenBLAS's LU turns multithreaded (~180 here), which on a loaded
#: 2-core machine costs ~0.1 s per factorization instead of ~0.2 ms.
M_REF, M_CHECK = 160, 128


# ----------------------------------------------------------------------------- coefficients (MODEL.md 2, 3)
def coefficients(params: STZParams, cond: Condition, f: float) -> dict:
    """Nondimensional coefficients from the dimensional fields (MODEL.md sections 2-3), in numpy."""
    g = lambda v: float(np.asarray(v))
    is_p = g(cond.is_p) > 0.5
    p, mod0, w, alpha = g(cond.p), g(cond.modulus0), g(cond.omega), g(cond.alpha)
    eps0, epsZ = g(params.eps0), g(params.epsZ)
    c_k, c_f = (SQRT3, SQRT3) if is_p else (2.0, 1.0)
    chi1 = g(params.chi1_P) if is_p else g(params.chi1_S)
    chi = g(params.chi0) + chi1 * math.tanh((10.0 ** g(params.log10_p0) / p) ** (1.0 / 6.0) * f / c_f)  # Eq. 10
    s_hat = mod0 * f  # stress amplitude convention
    omega_stz = eps0 / (epsZ * p)
    x_hat = omega_stz * s_hat / chi
    return {"a": TWO_PI * alpha / w, "x_hat": x_hat, "K": c_k * eps0 * math.exp(-1.0 / chi) / f,
            "r0": s_hat / (g(params.s0_over_p) * p), "chi": chi, "alpha_over_w": alpha / w,
            "stiffness": alpha / w * math.cosh(x_hat)}


def observables(co: dict, Ic: float, Is: float, m_hat: float) -> dict:
    """SteadyState's definitions from the projections int q cos, int q sin (per unit K)."""
    qc, qs = co["K"] * Ic, co["K"] * Is
    jp, jpp = 1.0 + qc / math.pi, qs / math.pi
    return {"one_minus_ratio": (qc / math.pi) / jp, "modulus_ratio": 1.0 / jp, "loss": jpp / (jp**2 + jpp**2),
            "m_hat": m_hat, "jp_minus_1": qc / math.pi, "jpp": jpp}


# ----------------------------------------------------------------------------- Fourier collocation reference
@functools.cache
def antiperiodic_diff(M: int) -> np.ndarray:
    """d/dtau on tau_j = j / (2M), j < M, for period-1 functions with f(tau + 1/2) = -f(tau) (M even).
    From the periodic Fourier differentiation matrix on 2M points, 2 pi (-1)^k cot(pi k / 2M) / 2, with the
    second half of the columns folded back by antiperiodicity: 2 pi (-1)^(i-j) / sin(pi (i-j) / M)."""
    assert M % 2 == 0
    k = (np.arange(M)[:, None] - np.arange(M)[None, :])
    with np.errstate(divide="ignore"):
        D = TWO_PI * (-1.0) ** k / np.sin(math.pi * k / M)
    D[k == 0] = 0.0
    return D


def trig_interpolant(q_half: np.ndarray):
    """Trigonometric interpolant tau -> q(tau) of antiperiodic samples q_half at tau_j = j / 2M (odd harmonics)."""
    n = 2 * q_half.size
    Q = np.fft.rfft(np.concatenate([q_half, -q_half]))[: n // 2] / n  # the Nyquist term is an even harmonic: 0
    k = np.arange(n // 2)
    return lambda tau: float(2.0 * (Q[1:] * np.exp(1j * TWO_PI * k[1:] * tau)).real.sum() + Q[0].real)


def maximize(fun, t_lo: float, t_hi: float) -> float:
    """max of fun on [t_lo, t_hi] (bounded scalar search; fun is smooth with one maximum there)."""
    res = minimize_scalar(lambda t: -fun(t), bounds=(t_lo, t_hi), method="bounded", options={"xatol": 1e-12})
    return -float(res.fun)


def collocation(a: float, x_hat: float, r0: float, M: int = M_REF) -> dict:
    """Periodic steady state of the q equation (module docstring) by Fourier collocation + Newton."""
    tau = np.arange(M) / (2.0 * M)
    s, c = np.sin(TWO_PI * tau), np.cos(TWO_PI * tau)
    x = x_hat * s
    th, ch = np.tanh(x), np.cosh(x)
    xd = TWO_PI * x_hat * c
    cc = r0 * s
    ach = a * ch
    B = th * xd - ach * (1.0 - th * cc)
    S = a * xd / ch
    D = antiperiodic_diff(M)

    def jacobian(q, r):
        return D - np.diag(B - 2.0 * r * s * q)

    def newton(q, r, lu):
        """Chord iterations on the collocation equations with the LU of an earlier Jacobian, refreshed
        (at the current iterate: a Newton step) whenever the steps shrink by less than a factor 4."""
        prev = np.inf
        for _ in range(100):
            dq = lu_solve(lu, D @ q - (B * q - r * s * q * q + S))
            q = q - dq
            if not np.all(np.isfinite(q)):
                return None
            step = np.max(np.abs(dq)) / np.max(np.abs(q))
            if step <= 1e-14:
                return q
            if step > 0.25 * prev:
                lu = lu_factor(jacobian(q, r))
            prev = step
        return None

    lu0 = lu_factor(jacobian(0.0, 0.0))
    q = lu_solve(lu0, S)  # exact at r0 = 0 (the equation is linear there)
    q_new = newton(q, r0, lu0)
    if q_new is None:  # continuation in r0
        for r in np.linspace(0.0, r0, 6)[1:]:
            q = newton(q, r, lu_factor(jacobian(q, r)))
            assert q is not None, f"collocation Newton failed at a={a}, x_hat={x_hat}, r0={r}"
        q_new = q
    q = q_new
    # the collocation residual after the last Newton / chord step (<= 1e-14 relative): achieved 1.1e-12 of max|S|
    # over every point and grid of these tests (the step times D's norm); tol 1e-11 (10x; was 1e-9)
    assert np.max(np.abs(D @ q - (B * q - cc * q * q + S))) <= 1e-11 * np.max(np.abs(S)) + 1e-300
    d = q / ach  # tanh x - m
    m = th - d
    # projections: integrands have period 1/2, so int_0^1 = mean over the half-period grid
    Ic = float(np.mean(q * c))
    Is_direct = float(np.mean(q * s))
    Is = float(np.mean(TWO_PI * d * c / ((1.0 - m * cc) * (1.0 - th * cc))))
    # m_hat: m is largest where q = 0 (m' = a h (1 - m c)); there m = tanh x. The maximum of
    # m(tau) = tanh x - q(tau) / (a cosh x) from q's trigonometric interpolant, around the grid's argmax
    # (a vertex: the value is insensitive to where in the bracket it is found).
    qi = trig_interpolant(q)
    m_of = lambda t: math.tanh(x_hat * math.sin(TWO_PI * t)) - qi(t) / (a * math.cosh(x_hat * math.sin(TWO_PI * t)))
    j = int(np.argmax(m))
    m_hat = maximize(m_of, tau[j] - 1.0 / (2 * M), tau[j] + 1.0 / (2 * M))
    assert m_hat >= m.max() - 1e-15 and abs(m_hat) <= 1.0
    return {"Ic": Ic, "Is": Is, "Is_direct": Is_direct, "m_hat": m_hat, "q0": float(q[0]),
            "q_max": float(np.abs(q).max()), "forms_change": abs(Is_direct / Is - 1.0)}


# ----------------------------------------------------------------------------- Radau (second method)
def radau_shooting(a: float, x_hat: float, r0: float, q0: float, rtol: float = 1e-9) -> dict:
    """Half-period shooting with scipy Radau (analytic Jacobian), one Newton step from q(0) = q0.

    State y = [q, S, int q cos, int q sin, int S cos, int S sin] over tau in [0, 1/2], S = dq / dq0 (the
    variational equation). The antiperiodic residual r = q(1/2) + q0 gives the Newton step
    dq0 = -r / (1 + S(1/2)), and every output is corrected to first order in dq0 (from q0 within ~1e-8 of the
    orbit the error left is ~1e-16): the periodic q(0), the projections over the period (twice the half
    period's) and m_hat = max m, m = tanh x - (q + S dq0) / (a cosh x) on the dense output, near the event q = 0."""

    def parts(t):
        s, c = math.sin(TWO_PI * t), math.cos(TWO_PI * t)
        x = x_hat * s
        return s, c, math.tanh(x), math.cosh(x), TWO_PI * x_hat * c, r0 * s

    def rhs(t, y):
        q, S = y[0], y[1]
        s, c, th, ch, xd, cc = parts(t)
        fq = th * xd - a * ch * (1.0 - th * cc) - 2.0 * cc * q
        dq = (th * xd - a * ch * (1.0 - th * cc)) * q - cc * q * q + a * xd / ch
        return [dq, fq * S, q * c, q * s, S * c, S * s]

    def jac(t, y):
        s, c, th, ch, xd, cc = parts(t)
        J = np.zeros((6, 6))
        J[0, 0] = J[1, 1] = th * xd - a * ch * (1.0 - th * cc) - 2.0 * cc * y[0]
        J[1, 0] = -2.0 * cc * y[1]
        J[2, 0], J[3, 0], J[4, 1], J[5, 1] = c, s, c, s
        return J

    event = lambda t, y: y[0]
    event.direction = -1.0
    aq, ai = 1e-3 * rtol * TWO_PI * x_hat, 1e-3 * rtol * x_hat
    sol = solve_ivp(rhs, (0.0, 0.5), [q0, 1.0, 0.0, 0.0, 0.0, 0.0], method="Radau", jac=jac, rtol=rtol,
                    atol=[aq, 1e-3 * rtol, ai, ai, 1e-3 * rtol, 1e-3 * rtol], dense_output=True, events=event)
    assert sol.success, sol.message
    assert sol.t_events[0].size > 0, "no maximum of m"
    q_half, S_half, Ac, As, Bc, Bs = sol.y[:, -1]
    dq0 = -(q_half + q0) / (1.0 + S_half)
    t_ev = float(sol.t_events[0][0])

    def m_of(t):
        q, S = sol.sol(t)[:2]
        x = x_hat * math.sin(TWO_PI * t)
        return math.tanh(x) - (q + S * dq0) / (a * math.cosh(x))

    m_hat = maximize(m_of, max(t_ev - 0.01, 0.0), min(t_ev + 0.01, 0.5))
    return {"q0": q0 + dq0, "Ic": 2.0 * (Ac + Bc * dq0), "Is": 2.0 * (As + Bs * dq0), "m_hat": m_hat,
            "steps": sol.t.size}


# ----------------------------------------------------------------------------- test points
BASE = {"chi0": 0.065, "chi1_S": 0.02, "chi1_P": 0.013, "log10_p0": math.log10(2.2e31)}


def place(wave: str, log10_aw: float, x_hat: float, r0: float, p: float = 0.1e6, f: float = 1e-4,
          f_drive_hz: float = 5000.0):
    """(params, cond, f) with the given table coordinates: modulus0 from x_hat (chi from Eq. 10 at p, f),
    s0_over_p from r0, alpha = 10^log10_aw w. eps0, epsZ: the paper's."""
    params = STZParams(**BASE)
    co = coefficients(params, Condition(is_p=float(wave == "P"), p=p, modulus0=1.0, omega=1.0, alpha=1.0), f)
    s_hat = x_hat * co["chi"] * params.epsZ * p / params.eps0
    w = TWO_PI * f_drive_hz
    params = STZParams(**BASE, s0_over_p=s_hat / (r0 * p))
    cond = Condition(is_p=float(wave == "P"), p=p, modulus0=s_hat / f, omega=w, alpha=10.0**log10_aw * w)
    return params, cond, f


def regression_point():
    """P wave, p = 0.05 MPa, v0 = 240.83 m/s, alpha = 3.3636e5 1/s, f = 1e-4, chi0 = 0.062, chi1_P = 0.015,
    log10_p0 = 31 (as `stzjax predict --wave P --p-MPa 0.05 --v0 240.83 --alpha 3.3636e5 --param ...` builds
    them: make_condition with the default rho, L and omega = pi v0 / L)."""
    params = STZParams(chi0=0.062, chi1_P=0.015, log10_p0=31.0)
    return params, make_condition("P", 0.05e6, 3.3636e5, v0=240.83), 1e-4


# name: (point, target stiffness or None)
POINTS = {
    "stiff_1e5": (place("S", 1.0, 9.9, 0.5), 1e5),
    "stiff_1e7": (place("S", 2.0, 12.2, 0.6), 1e7),
    "edge_quasistatic": (place("P", 3.9, 13.8, 0.7), 4e9),  # alpha/w, x_hat and r0 all near the table's edge
    "edge_lagging": (place("S", -1.9, 13.9, 0.74), 7e3),  # alpha/w near its lower edge, x_hat and r0 near theirs
    "regression": (regression_point(), 2.7e5),
}
DIRECT = ["stiff_1e5", "stiff_1e7", "edge_quasistatic", "edge_lagging"]
#: where the Radau cross-check runs (~0.5 s each; stiff_1e5 agrees likewise, 4.4e-13 on int q sin, offline)
RADAU_POINTS = ["stiff_1e7", "edge_quasistatic", "edge_lagging", "regression"]


def random_points(n: int = 8, seed: int = 20261214):
    rng = np.random.default_rng(seed)
    la = rng.uniform(*element_table.LOG10_AW, n)
    xh = rng.uniform(0.05, element_table.TABLE_X_HAT_MAX, n)
    r0 = rng.uniform(0.02, element_table.R0_MAX, n)
    waves = rng.choice(["S", "P"], n)
    return {f"random_{i}": (place(str(waves[i]), la[i], xh[i], r0[i]), None) for i in range(n)}


ALL_POINTS = {**POINTS, **random_points()}


def as_jax(params, cond, f):
    """Every leaf a float64 array (one dtype and weak type for every point, so the points share one compiled
    solve)."""
    to = lambda t: jax.tree.map(lambda v: jnp.asarray(v, dtype=float), t)
    return to(params), to(cond), jnp.asarray(f, dtype=float)


# ----------------------------------------------------------------------------- fixtures (cached)
@pytest.fixture(scope="module")
def refs():
    out = {}
    for name, ((params, cond, f), _) in ALL_POINTS.items():
        co = coefficients(params, cond, f)
        r = collocation(co["a"], co["x_hat"], co["r0"])
        out[name] = {"co": co, "raw": r, "obs": observables(co, r["Ic"], r["Is"], r["m_hat"])}
    return out


@pytest.fixture(scope="module")
def direct():
    @functools.cache
    def solve(name):
        ss = steady_state(*as_jax(*POINTS[name][0]), kind="nonlinear", drive="stress")
        return {k: float(np.asarray(getattr(ss, k))) for k in ("modulus_ratio", "loss", "tan_delta", "m_hat",
                                                                 "result", "n_steps")}
    return solve


def stacked(names):
    """(params, cond, f) of the named points, every leaf stacked into a (n,) array (one batched call)."""
    pts = [as_jax(*ALL_POINTS[n][0]) for n in names]
    stack = lambda trees: jax.tree.map(lambda *v: jnp.stack(v), *trees)
    return stack([p[0] for p in pts]), stack([p[1] for p in pts]), jnp.stack([p[2] for p in pts])


@pytest.fixture(scope="module")
def table():
    """element_table.steady_state at all points in one batched call."""
    names = list(ALL_POINTS)
    params, cond, f = stacked(names)
    # jitted (one compile, kept by the persistent compilation cache): op by op it takes ~1.4 s
    tb, coords = jax.jit(lambda *z: (element_table.steady_state(*z), element_table.table_coordinates(*z)))(
        params, cond, f)
    coords = np.stack([np.asarray(v) for v in coords], axis=1)
    return {n: {"modulus_ratio": float(tb.modulus_ratio[i]), "tan_delta": float(tb.tan_delta[i]),
                "m_hat": float(tb.m_hat[i]), "result": int(tb.result[i]), "coords": coords[i]}
            for i, n in enumerate(names)}


def rel(x, y):
    return abs(x / y - 1.0)


# ----------------------------------------------------------------------------- tests: the reference itself
def test_points_are_placed(refs, table):
    """Own coefficients = element.element_args (sanity, rtol 1e-13); own stiffness = element.stiffness_ratio
    and within a factor 2 of its target; every point inside the table's domain."""
    names = list(ALL_POINTS)
    batch = stacked(names)
    args = element.element_args(*batch)
    stiff = np.asarray(element.stiffness_ratio(*batch))
    for i, name in enumerate(names):
        co, target = refs[name]["co"], ALL_POINTS[name][1]
        # achieved 2.2e-16 (coefficients, stiffness) and 1.1e-16 (table coordinates): rounding; tol 1e-13 (the floor
        # for closed-form quantities; was 1e-12)
        for k in ("a", "x_hat", "K", "r0"):
            assert rel(float(getattr(args, k)[i]), co[k]) < 1e-13, (name, k)
        assert rel(stiff[i], co["stiffness"]) < 1e-13, name
        if target is not None:
            assert target / 2 <= stiff[i] <= 2 * target, (name, stiff[i], target)
        la, xh, r0 = table[name]["coords"]
        assert rel(la, math.log10(co["alpha_over_w"])) < 1e-13 and rel(xh, co["x_hat"]) < 1e-13, name
        assert rel(r0, co["r0"]) < 1e-13, name
        assert element_table.LOG10_AW[0] <= la <= element_table.LOG10_AW[1], name
        assert 0.0 < xh <= element_table.TABLE_X_HAT_MAX and 0.0 <= r0 <= element_table.R0_MAX, name


def test_reference_converged(refs):
    """The collocation is resolved: 160 vs 128 points per half period at the five named points (the stiffest
    and the domain's edges), relative 1e-9 on int q cos, int q sin, m_hat (achieved <= 8e-11, int q sin at
    edge_quasistatic: the error of the 128-point solution; 160 vs 512 points agree to <= 1.4e-13); and the two
    forms of int q sin agree at all 13 points, relative 1e-10 (achieved <= 6.7e-13, at edge_quasistatic, where the
    loss is ~w / alpha small)."""
    for name, r in refs.items():
        assert r["raw"]["forms_change"] < 1e-10, (name, r["raw"]["forms_change"])
    for name in POINTS:
        co, raw = refs[name]["co"], refs[name]["raw"]
        coarse = collocation(co["a"], co["x_hat"], co["r0"], M_CHECK)
        for k in ("Ic", "Is", "m_hat"):
            assert rel(coarse[k], raw[k]) < 1e-9, (name, k, coarse[k], raw[k])


def test_reference_linear_limit():
    """x_hat -> 0, r0 = 0: the closed form of the linearized element (MODEL.md 3; with e^{-i w t}):
    int q cos = pi a^2 x_hat / (a^2 + 4 pi^2), int q sin = 2 pi^2 a x_hat / (a^2 + 4 pi^2),
    m_hat = a x_hat / sqrt(a^2 + 4 pi^2), at alpha/w from 1e-2 to 1e4. Relative 1e-11 at x_hat = 1e-6 (achieved
    <= 4.3e-13: the O(x_hat^2) nonlinearity, ~3 x_hat^2 / 8, plus rounding)."""
    xh = 1e-6
    for la in (-2.0, -1.0, 0.0, 2.0, 4.0):
        a = TWO_PI * 10.0**la
        den = a * a + TWO_PI**2
        r = collocation(a, xh, 0.0)
        assert rel(r["Ic"], math.pi * a * a * xh / den) < 1e-11, la
        assert rel(r["Is"], 2.0 * math.pi**2 * a * xh / den) < 1e-11, la
        assert rel(r["m_hat"], a * xh / math.sqrt(den)) < 1e-11, la


def test_reference_radau_cross_check(refs):
    """Half-period shooting with scipy Radau (rtol 1e-9, one Newton step with the variational equation) from
    the collocation's q(0) at four named points: the periodic orbits agree, |q0_radau - q0_colloc| < 1e-7 max|q|
    (achieved <= 6e-9, stiff_1e7: the collocation's pointwise error at 160 points, in harmonics ~160 that leave
    the first-harmonic projections alone; vs 512 points it is <= 4e-11), and int q cos, int q sin, m_hat agree
    to relative 1e-9 (achieved <= 2.4e-12 / 3.6e-11 (edge_quasistatic) / 1.1e-14; at rtol 1e-11: 3.7e-13 /
    4.8e-12 / 1.1e-14, so the remaining difference is Radau's)."""
    for name in RADAU_POINTS:
        co, raw = refs[name]["co"], refs[name]["raw"]
        rd = radau_shooting(co["a"], co["x_hat"], co["r0"], raw["q0"])
        assert abs(rd["q0"] - raw["q0"]) < 1e-7 * raw["q_max"], (name, rd["q0"], raw["q0"])
        for k in ("Ic", "Is", "m_hat"):
            assert rel(rd[k], raw[k]) < 1e-9, (name, k, rd[k], raw[k])


# ----------------------------------------------------------------------------- tests: the library
#: steady_state vs the reference, relative, on 1 - modulus_ratio, loss and m_hat: the target accuracy of the
#: direct solve (it runs at rtol 1e-10; the reference is good to <= 4e-11, test_reference_radau_cross_check).
DIRECT_RTOL = 1e-6
#: Achieved (library of 2026-12-16 with the deviation-form stiff path, steady_state's defaults), relative
#: errors 1 - modulus_ratio / loss / m_hat:
#:   stiff_1e5         (stiffness 1.0e5)  7.7e-12 / 1.3e-10 / 0        margin > 7000
#:   stiff_1e7         (stiffness 9.9e6)  3.6e-11 / 9.2e-9  / 2e-16    margin 100
#:   edge_quasistatic  (stiffness 3.9e9)  1.4e-10 / 2.1e-6  / 1e-16    relative to the loss alone; the loss
#:                     error grows ~ 2.6e-10 alpha/w at rtol 1e-10 (alpha/w = 7.9e3 here; random_1, alpha/w = 2.7e3,
#:                     has 5.4e-7; with rtol=1e-11 edge_quasistatic has 3.4e-7, rtol=1e-12 1.1e-7), so the loss is
#:                     judged relative to the compliance change max(|loss|, |1 - modulus_ratio|) (see
#:                     _check_direct). Three independent evaluations of the reference's loss agree to <= 4e-11
#:                     here (two quadrature forms, Radau).
#:   edge_lagging      (stiffness 6.9e3)  2.2e-11 / 5.6e-11 / 1.1e-14  margin > 1e4
#:   regression        (stiffness 2.7e5)  8.7e-12 / 3.4e-10 / 4e-16    margin 3000
#: At the committed library before the deviation-form path (HEAD 4dc18e5) all but edge_lagging return result 1
#: (MAX_STEPS: the standard form's h = sinh x - m cosh x cancels), edge_lagging agrees to 4.2e-10.


def _check_direct(name, refs, direct):
    ss, ref = direct(name), refs[name]["obs"]
    assert ss["result"] == 0, (f"{name}: steady_state result {int(ss['result'])}: "
                               f"{describe_result(int(ss['result']))} (stiffness {refs[name]['co']['stiffness']:.3g})")
    # the loss relative to the whole complex compliance change (|loss| and |1 - modulus_ratio| together): near
    # the quasi-static limit the loss is ~w / alpha of it, and the solve's absolute error on its projections
    # (~rtol) is ~rtol alpha / w relative to the loss alone (edge_quasistatic: 2.1e-6 of the loss, 1e-10 here)
    scale = max(abs(ref["loss"]), abs(ref["one_minus_ratio"]))
    errs = {"one_minus_ratio": rel(1.0 - ss["modulus_ratio"], ref["one_minus_ratio"]),
            "loss": abs(ss["loss"] - ref["loss"]) / scale, "m_hat": rel(ss["m_hat"], ref["m_hat"])}
    assert max(errs.values()) < DIRECT_RTOL, (name, errs)


@pytest.mark.parametrize("name", DIRECT)
def test_direct_matches_reference(name, refs, direct):
    """steady_state(kind="nonlinear", drive="stress") vs the reference: result 0 and relative DIRECT_RTOL
    (1e-6) on 1 - modulus_ratio, loss and m_hat (achieved: the table above DIRECT_RTOL)."""
    _check_direct(name, refs, direct)


#: The table's stated accuracy: table_info()["max_abs_error"] (L_c 1.1e-5, L_s 1.8e-5, L_m 1.9e-5: the largest
#: error of log(J' - 1), log(J''), log(m_hat) against direct solves at 400 random points of its domain), used
#: as the tolerance on the same log-ratios against this reference.
TABLE_SAFETY = 1.0


def table_errors(tb: dict, ref: dict) -> dict:
    """|log| of the table's J' - 1, J'' (= tan_delta J') and m_hat over the reference's (the table's L_c, L_s, L_m)."""
    jp = 1.0 / tb["modulus_ratio"]
    return {"L_c": abs(math.log((jp - 1.0) / ref["jp_minus_1"])),
            "L_s": abs(math.log(tb["tan_delta"] * jp / ref["jpp"])),
            "L_m": abs(math.log(tb["m_hat"] / ref["m_hat"]))}


def test_table_matches_reference(refs, table):
    """element_table.steady_state vs the reference at the 5 named and 8 random points: result 0 and
    L_c, L_s, L_m errors within TABLE_SAFETY x the stored max_abs_error. Achieved: worst L_c 1.9e-6 (random_5,
    0.18 of its tolerance), L_s 4.3e-6 (edge_lagging, 0.24), L_m 1.6e-6 (edge_lagging, 0.08): margin >= 4."""
    acc = element_table.table_info()["max_abs_error"]
    for name in ALL_POINTS:
        tb = table[name]
        assert tb["result"] == 0, (name, tb["result"], describe_result(tb["result"]))
        errs = table_errors(tb, refs[name]["obs"])
        for k, e in errs.items():
            assert e < TABLE_SAFETY * acc[k], (name, k, e, acc[k])


def test_regression_point(refs, direct, table):
    """The regression case (P wave, p = 0.05 MPa, v0 = 240.83 m/s, alpha = 3.3636e5 1/s, f = 1e-4, chi0 = 0.062,
    chi1_P = 0.015, log10_p0 = 31; x_hat = 11.1, r0 = 0.557, alpha/w = 8.2, stiffness 2.7e5): steady_state
    returns result 0 and agrees with the reference to DIRECT_RTOL (achieved 8.7e-12 / 3.4e-10 / 4e-16), and the
    table agrees with the reference and with steady_state to its stated accuracy (achieved L_c 2.9e-7, L_s 3.5e-7,
    L_m 1.1e-8 against both: margin >= 30)."""
    _check_direct("regression", refs, direct)
    ss, tb = direct("regression"), table["regression"]
    acc = element_table.table_info()["max_abs_error"]
    assert tb["result"] == 0, describe_result(tb["result"])
    for k, e in table_errors(tb, refs["regression"]["obs"]).items():
        assert e < TABLE_SAFETY * acc[k], ("vs reference", k, e, acc[k])
    jp_ss = 1.0 / ss["modulus_ratio"]
    ss_obs = {"jp_minus_1": jp_ss - 1.0, "jpp": ss["tan_delta"] * jp_ss, "m_hat": ss["m_hat"]}
    for k, e in table_errors(tb, ss_obs).items():
        assert e < TABLE_SAFETY * acc[k], ("vs steady_state", k, e, acc[k])
