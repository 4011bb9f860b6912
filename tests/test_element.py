"""Driven STZ element: closed-form identities, independent scipy Radau reference, periodic steady
state vs long transient, gradients vs central finite differences, and visible failures.

Compile time dominates: every jitted function is built once at module level and called on vmapped
batches of static shape."""

from __future__ import annotations

import math

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

import stzjax
import stzjax.solve
from stzjax import closed_form as cf
from stzjax.results import Result, SolveError, describe_result
from stzjax.solve import check_result, loop, steady_state

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_element")

P = stzjax.STZParams()

# (wave, p [Pa], f, alpha / w): spans f in [1e-6, 1e-4], p in [0.071, 2.263] MPa, alpha/w in [0.05, 30]
GRID = [
    ("S", 0.071e6, 1e-4, 0.05),
    ("S", 0.141e6, 1e-5, 1.0),
    ("S", 2.263e6, 1e-6, 30.0),
    ("P", 0.071e6, 1e-5, 5.0),
    ("P", 0.566e6, 1e-4, 0.3),
    ("S", 0.566e6, 3e-5, 10.0),
]


def make_cond(wave, p, ratio):
    w = float(stzjax.reconstructed_condition(wave, p).omega)
    return stzjax.reconstructed_condition(wave, p, alpha=ratio * w)


def stack(conds):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *conds)


# every batch has the same static shape (7 points) so that each jitted function compiles once
STRONG = ("S", 0.071e6, 1e-4, None)  # paper-default alpha at p = 0.071 MPa; linear m_hat = 2.7 > 1


def cond_batch(points):
    return stack([stzjax.reconstructed_condition(w, p) if r is None else make_cond(w, p, r) for w, p, _, r in points])


BATCH = GRID + [STRONG]
B_COND = cond_batch(BATCH)
B_F = jnp.array([g[2] for g in BATCH])
LIN_COND, LIN_F = B_COND, B_F


def batched(**kw):
    return jax.jit(jax.vmap(lambda c, f: steady_state(P, c, f, **kw)))


SS = {
    ("linear", "stress", "shooting"): batched(kind="linear", drive="stress"),
    ("linear", "strain", "shooting"): batched(kind="linear", drive="strain"),
    ("nonlinear", "stress", "shooting"): batched(kind="nonlinear", drive="stress"),
    ("nonlinear", "stress", "transient"): batched(kind="nonlinear", drive="stress", method="transient"),
    ("nonlinear", "strain", "shooting"): batched(kind="nonlinear", drive="strain"),
}
# strain drive, nonlinear: the mean-stress offset is conserved by the linearized element and relaxes only
# through the factor (1 - m s / s0), a slow mode (~1e-2 per period at the P-wave point below). The plain
# transient then needs hundreds of periods; the shooting solve is unaffected. Periods given explicitly:
STRAIN_TRANSIENT = jax.jit(jax.vmap(lambda c, f, n: steady_state(P, c, f, kind="nonlinear", drive="strain",
                                                                  method="transient", n_transient_periods=n)))
STRAIN_SLOW = [0, 3, 4]  # given 400, 400, 800 periods (("P", 0.566 MPa, 1e-4, 0.3): 400 reach only 1.5e-9)
STRAIN_TOO_SLOW = 6  # STRONG point: ~4e-3 per period, still 6e-10 after 1600 periods; not compared


def rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1.0)


def _nonlinear_results(method):
    out = {}
    for drive in ("stress", "strain"):
        if (drive, method) == ("strain", "transient"):
            n = stzjax.solve.default_transient_periods(B_COND).at[jnp.array(STRAIN_SLOW)].set(
                jnp.array([400.0, 400.0, 800.0]))
            ss = STRAIN_TRANSIENT(B_COND, B_F, n)
        else:
            ss = SS[("nonlinear", drive, method)](B_COND, B_F)
        check_result(ss)
        out[drive] = ss
    return out


@pytest.fixture(scope="module")
def shooting_results():
    """drive -> the nonlinear batch's steady states by shooting (the calibration's path)."""
    return _nonlinear_results("shooting")


@pytest.fixture(scope="module")
def transient_results():
    """drive -> the same by long transients (two more compiles: the tests using them are `make examples`)."""
    return _nonlinear_results("transient")


# ----------------------------------------------------------------------------- closed form
def test_linear_stress_driven_reproduces_closed_form():
    ss = SS[("linear", "stress", "shooting")](LIN_COND, LIN_F)
    check_result(ss)
    # achieved (solve at rtol 1e-10): modulus ratio, in-phase compliance, storage 2.6e-13; m_hat 1.3e-11; loss 9.1e-12.
    # tols 2e-12 (8x), 1e-10 (8x), 5e-11 (5x); were 1e-8
    assert np.all(rel(ss.modulus_ratio, cf.modulus_ratio(P, LIN_COND, LIN_F)) < 2e-12)
    # in-phase compliance: 1 / (modulus0 modulus_ratio) = modulus0 Re(1/mu*)
    J = 1.0 / cf.complex_modulus(P, LIN_COND, LIN_F)
    assert np.all(rel(1.0 / ss.modulus_ratio, LIN_COND.modulus0 * jnp.real(J)) < 2e-12)
    assert np.all(rel(ss.m_hat, cf.m_hat_linear(P, LIN_COND, LIN_F, drive="stress")) < 1e-10)
    st, lo = cf.storage_loss(P, LIN_COND, LIN_F)
    assert np.all(rel(ss.storage, st / LIN_COND.modulus0) < 2e-12)
    assert np.all(rel(ss.loss, lo / LIN_COND.modulus0) < 5e-11)


def test_linear_strain_driven_reproduces_re_and_im_of_mu():
    ss = SS[("linear", "strain", "shooting")](LIN_COND, LIN_F)
    check_result(ss)
    mu = cf.complex_modulus(P, LIN_COND, LIN_F) / LIN_COND.modulus0
    # achieved: storage, modulus ratio 3.3e-13; loss, tan_delta, dissipation 6.4e-12. tols 2e-12 (6x), 5e-11 (8x);
    # were 1e-8
    assert np.all(rel(ss.storage, jnp.real(mu)) < 2e-12)
    assert np.all(rel(ss.loss, -jnp.imag(mu)) < 5e-11)
    assert np.all(rel(ss.modulus_ratio, cf.modulus_ratio(P, LIN_COND, LIN_F)) < 2e-12)
    assert np.all(rel(ss.tan_delta, -jnp.imag(mu) / jnp.real(mu)) < 5e-11)
    # dissipation = pi gamma_hat^2 mu''
    assert np.all(rel(ss.dissipation, math.pi * LIN_F**2 * LIN_COND.modulus0 * -jnp.imag(mu)) < 5e-11)
    # the closed form's strain drive: the linear element's stress of strain f is |mu*| f, so its m_hat is the
    # strain-controlled element's
    assert np.all(rel(ss.m_hat, cf.m_hat_linear(P, LIN_COND, LIN_F, drive="strain")) < 1e-10)


@pytest.mark.long  # a limit over a drive sweep of direct solves: make examples (CI runs both)
def test_nonlinear_tends_to_linear_as_f_to_zero():
    fs = jnp.array([1e-6, 1e-7, 1e-8] * 2 + [1e-8])
    cond = cond_batch([("S", 0.141e6, 0, 1.0)] * 3 + [("P", 0.566e6, 0, 0.3)] * 3 + [("S", 2.263e6, 0, 30.0)])
    for drive in ("stress", "strain"):
        nl = SS[("nonlinear", drive, "shooting")](cond, fs)
        lin = SS[("linear", drive, "shooting")](cond, fs)
        check_result(nl), check_result(lin)
        d_soft = np.abs((nl.modulus_ratio - lin.modulus_ratio) / (1.0 - lin.modulus_ratio))
        d_m = rel(nl.m_hat, lin.m_hat)
        # the nonlinear correction is O(x_hat^2): falls ~100x per decade of f. It is the physics, not an error: at
        # f = 1e-8 achieved d_soft <= 2.8e-8, d_m <= 1.0e-8 (both drives); tols 1e-7 (3.6x), 5e-8 (4.9x); were 1e-6.
        # Per decade achieved 98.6 .. 100.0 (theory 100); the bound 30 per decade is theory with a 3x allowance
        assert np.all(d_soft[2::3] < 1e-7) and np.all(d_m[2::3] < 5e-8), (d_soft, d_m)
        for i in (0, 3):
            assert d_soft[i + 2] < d_soft[i + 1] / 30 < d_soft[i] / 900, d_soft
            assert d_m[i + 2] < d_m[i + 1] / 30 < d_m[i] / 900, d_m


# ----------------------------------------------------------------------------- bounds
LOOPS = {d: jax.jit(jax.vmap(lambda c, f, d=d: loop(P, c, f, kind="nonlinear", drive=d, n=257, with_result=True)))
         for d in ("stress", "strain")}


@pytest.mark.long  # compiles the loop for both drives (~50 s cold): `make examples` (CI)
@pytest.mark.parametrize("drive", ["stress", "strain"])
def test_m_bounded_and_loops_close(drive):
    # the batch ends with a strongly driven point whose *linear* m_hat is 2.7 > 1 (at the stress modulus0 f)
    cond, fs = B_COND, B_F
    assert float(cf.m_hat_linear(P, cond, fs, drive=drive)[-1]) > 1.0
    t, s, gamma, m, code = LOOPS[drive](cond, fs)
    assert np.all(np.asarray(code) == Result.OK)
    assert np.all(np.isfinite(m)) and np.all(np.abs(m) <= 1.0)
    # one steady period: the loop closes and is antisymmetric about its centre. Achieved, of the amplitude:
    # closure of s 2.4e-16 (stress) / 2.3e-14 (strain), of gamma 2.8e-13 / 2.4e-16, antisymmetry 5.5e-11 / 1.2e-16;
    # tols 2e-13 (9x), 2e-12 (7x), 5e-10 (9x); were 1e-8, 1e-7, 1e-7
    assert np.allclose(s[:, 0], s[:, -1], rtol=0, atol=2e-13 * np.abs(s).max())
    assert np.allclose(gamma[:, 0], gamma[:, -1], rtol=0, atol=2e-12 * np.abs(gamma).max())
    assert np.allclose(gamma[:, 128], -gamma[:, 0], rtol=0, atol=5e-10 * np.abs(gamma).max())
    # loop area (trapezoid of oint s dgamma) matches the first-harmonic dissipation. The trapezoid's bias on a first
    # harmonic is h^2 / 6 = 1.004e-4 at h = 2 pi / 256 (theory); achieved 1.004e-4 at every point; tol 5e-4 (5x;
    # was 2e-3)
    ss = SS[("nonlinear", drive, "shooting")](cond, fs)
    area = np.sum(0.5 * (s[:, 1:] + s[:, :-1]) * np.diff(gamma, axis=1), axis=1)
    assert np.all(rel(area, ss.dissipation) < 5e-4)


@pytest.mark.long  # two shooting compiles of its own; make test checks the loss per cycle (tests/test_dissipation.py)
def test_dissipation_nonnegative(shooting_results):
    for ss in shooting_results.values():
        assert np.all(np.asarray(ss.dissipation) >= 0.0)
    for key in (("linear", "stress", "shooting"), ("linear", "strain", "shooting")):
        assert np.all(np.asarray(SS[key](LIN_COND, LIN_F).dissipation) >= 0.0)


# ----------------------------------------------------------------------------- scipy reference
def _radau_reference(wave, p, f, ratio):
    """Independent numpy/scipy implementation of the stress-driven nonlinear element (Eqs. 4-5), physical time:
    the periodic orbit by a root of scipy's period map, then one period with the Fourier projections."""
    cond = make_cond(wave, p, ratio)
    w, alpha, mod0 = float(cond.omega), float(cond.alpha), float(cond.modulus0)
    eps0, epsZ, chi0 = 1.5, 0.5, 0.065
    chi1, c_f, c_k = (0.02, 1.0, 2.0) if wave == "S" else (0.013, math.sqrt(3), math.sqrt(3))
    chi = chi0 + chi1 * math.tanh((2.2e31 / p) ** (1 / 6) * f / c_f)
    Om, s0, s_hat = eps0 / (epsZ * p), 0.5 * p, mod0 * f
    rate_g = c_k * alpha * eps0 * math.exp(-1.0 / chi) / f  # d(gpl/f)/dt per unit (sinh x - m cosh x)

    def dm(t, m):
        m = m[0]
        s = s_hat * np.sin(w * t)
        x = Om * s / chi
        return alpha * (np.sinh(x) - m * np.cosh(x)) * (1.0 - m * s / s0)

    def jac(t, m):
        m = m[0]
        s = s_hat * np.sin(w * t)
        x = Om * s / chi
        return np.array([[alpha * (-np.cosh(x) * (1 - m * s / s0) - (np.sinh(x) - m * np.cosh(x)) * s / s0)]])

    def full(t, y):
        s = s_hat * np.sin(w * t)
        x = Om * s / chi
        h = np.sinh(x) - y[0] * np.cosh(x)
        dg = rate_g * h
        return [alpha * h * (1.0 - y[0] * s / s0), dg, dg * np.cos(w * t), dg * np.sin(w * t)]

    T = 2 * math.pi / w
    # The periodic orbit as the fixed point of scipy's period map P(m0) = m(T; m0), by Brent's method on P(m0) - m0
    # over [-1, 1] (the map is a contraction there: m relaxes towards tanh x), then one period from it with the
    # Fourier projections. (A long transient from m = 0 reaches the same orbit but needs ~100 periods where
    # alpha / w = 0.05.)
    def period_gap(m0):
        r = solve_ivp(lambda t, y: [dm(t, y)], (0.0, T), [m0], method="Radau", rtol=1e-11, atol=1e-15, jac=jac)
        return float(r.y[0, -1]) - m0

    m_k = brentq(period_gap, -1.0, 1.0, xtol=1e-15, rtol=1e-15)
    last = solve_ivp(full, (0.0, T), [m_k, 0.0, 0.0, 0.0], method="Radau", rtol=1e-10,
                     atol=1e-14, dense_output=True)
    qc = last.y[2, -1]
    ts = np.linspace(0.0, T, 2001)
    ms = last.sol(ts)[0]

    def extremum(sign):
        i = int(np.argmax(sign * ms))
        lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)]
        r = minimize_scalar(lambda t: -sign * last.sol(t)[0], bounds=(lo, hi), method="bounded",
                            options=dict(xatol=1e-13 * T))
        return -r.fun * sign

    return 1.0 / (1.0 + qc / math.pi), 0.5 * (extremum(1) - extremum(-1))


@pytest.fixture(scope="module")
def radau():
    return np.array([_radau_reference(*g) for g in GRID])


@pytest.mark.long  # a second independent reference (scipy Radau, ~50 s of Python); test_independent_element's reference
# covers the same element in make test
def test_scipy_radau_agrees(shooting_results, radau):
    ss = jax.tree.map(lambda x: x[: len(GRID)], shooting_results["stress"])
    # achieved against the period-map reference: modulus ratio 1.7e-13, m_hat 1.6e-11 relative (1.8e-11 against the
    # long-transient reference it replaced); tolerances ~6x those (the long transient agrees with shooting to 2e-11:
    # test_shooting_agrees_with_long_transient)
    assert np.all(rel(ss.modulus_ratio, radau[:, 0]) < 1e-12), rel(ss.modulus_ratio, radau[:, 0])
    assert np.all(rel(ss.m_hat, radau[:, 1]) < 1e-10), rel(ss.m_hat, radau[:, 1])


# ----------------------------------------------------------------------------- steady state vs transient
@pytest.mark.long  # compiles the long transients of both drives (~20 s cold): `make examples` (CI)
def test_shooting_agrees_with_long_transient(shooting_results, transient_results):
    # achieved, stress: <= 4.3e-12 (m_hat; modulus ratio 1.1e-13); tol 2e-11 (5x; was 1e-8). Strain: <= 6.7e-9 (loss
    # and dissipation; modulus ratio 2.8e-10): the transient's slow mode not yet decayed after its 400 / 800 periods,
    # a deterministic residual (not rounding); tol 1e-8 kept (1.5x: more periods would make the test slower)
    tol = {"stress": 2e-11, "strain": 1e-8}
    for drive in ("stress", "strain"):
        a, b = shooting_results[drive], transient_results[drive]
        for name in ("modulus_ratio", "storage", "loss", "m_hat", "dissipation"):
            err = rel(getattr(a, name), getattr(b, name))
            if drive == "strain":  # see STRAIN_TOO_SLOW; point 3's m_hat is at 1.4e-8 after 400 periods
                err = np.delete(err, [STRAIN_TOO_SLOW, 3] if name == "m_hat" else [STRAIN_TOO_SLOW])
            assert np.all(err < tol[drive]), (drive, name, err)
        assert np.all(np.asarray(a.n_rhs) < np.asarray(b.n_rhs))


# ----------------------------------------------------------------------------- gradients
THETA0 = jnp.array([P.chi0, P.chi1_S, P.chi1_P, P.log10_p0, 0.0, P.epsM])
THETA_NAMES = ("chi0", "chi1_S", "chi1_P", "log10_p0", "log_alpha", "epsM")
FD_STEP = jnp.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e3])


def _observables(theta, cond, f, method):
    params = eqx.tree_at(lambda q: (q.chi0, q.chi1_S, q.chi1_P, q.log10_p0, q.epsM), P,
                         (theta[0], theta[1], theta[2], theta[3], theta[5]))
    cond = eqx.tree_at(lambda c: c.alpha, cond, jnp.exp(jnp.log(cond.alpha) + theta[4]))
    # The long transient accumulates step-size-controller roughness over hundreds of periods; with
    # Tsit5 (the default) its outputs are smooth only to ~1e-10 relative, which central differences
    # of step 1e-4 turn into 1e-6 noise. The reference path is therefore integrated with Dopri8 here.
    kw = {"solver": dfx.Dopri8()} if method == "transient" else {}
    ss = steady_state(params, cond, f, kind="nonlinear", drive="stress", method=method, **kw)
    return jnp.stack([ss.modulus_ratio, ss.m_hat, cf.compaction_from_m_hat(params, cond, f, ss.m_hat)])


JAC = {m: jax.jit(jax.vmap(jax.jacrev(lambda th, c, f, m=m: _observables(th, c, f, m)), in_axes=(None, 0, 0)))
       for m in ("shooting", "transient")}
OBS = {m: jax.jit(jax.vmap(jax.vmap(lambda th, c, f, m=m: _observables(th, c, f, m), in_axes=(0, None, None)),
                           in_axes=(None, 0, 0)))
       for m in ("shooting", "transient")}


# the direct solve's gradient (element="ode"; ~70 s cold for shooting, ~30 s transient): `make examples` (CI). The
# default path's (the table's) gradients are make test's: tests/test_element_table.py, tests/test_calibration.py
@pytest.mark.long
@pytest.mark.parametrize("method", ["shooting", "transient"])
def test_gradients_match_central_differences(method):
    jac = np.asarray(JAC[method](THETA0, B_COND, B_F))  # (point, observable, theta)
    assert np.all(np.isfinite(jac))
    eye = np.eye(len(THETA0)) * np.asarray(FD_STEP)[:, None]
    thetas = jnp.concatenate([THETA0 + eye, THETA0 - eye])  # (2 n_theta, n_theta)
    vals = np.asarray(OBS[method](thetas, B_COND, B_F))  # (point, 2 n_theta, observable)
    n = len(THETA0)
    fd = (vals[:, :n] - vals[:, n:]) / (2 * np.asarray(FD_STEP))[None, :, None]  # (point, theta, obs)
    fd = np.transpose(fd, (0, 2, 1))
    checks = [(0, i) for i in range(5)] + [(1, i) for i in range(5)] + [(2, i) for i in range(6)]
    value = np.abs(vals[:, 0, :])  # (point, observable)
    for o, i in checks:
        g, d = jac[:, o, i], fd[:, o, i]
        # FD noise floor: adaptive-step outputs are smooth only to ~1e-12 relative, so a central difference
        # of step h carries ~2e-12 |value| / h (matters only where the derivative is tiny vs the value,
        # e.g. m_hat ~ 0.99 saturated at the strongest point).
        floor = 2e-12 * value[:, o] / float(FD_STEP[i])
        # achieved: at most 0.27 of the tolerance (3.7x): the compaction in chi0 (2.6e-6 relative, the central
        # difference's O(h^2) truncation, ~h^2 (2 / chi^2)^2 / 6 = 4e-6 in theory) and the transient's m_hat and
        # compaction in log_alpha (where the floor carries it). Theory-bound; not tightened
        ok = np.abs(g - d) <= 1e-5 * np.abs(d) + floor
        assert np.all(ok), (method, ("ratio", "m_hat", "compaction")[o], THETA_NAMES[i], g, d)


# ----------------------------------------------------------------------------- failures are visible
def _ratio_and_state(params, c, f, **kw):
    ss = steady_state(params, c, f, **kw)
    return ss.modulus_ratio, ss


# a failed solve returns flags and finite values (cannot poison a batched loss), and a finite gradient
FAIL_MAXSTEPS = jax.jit(jax.vmap(lambda c, f: steady_state(P, c, f, max_steps=8)))
FAIL_MAXSTEPS_GRAD = jax.jit(jax.vmap(jax.value_and_grad(lambda pp, c, f: _ratio_and_state(pp, c, f, max_steps=8),
                                                         has_aux=True), in_axes=(None, 0, 0)))
FAIL_NEWTON = jax.jit(jax.vmap(lambda c, f: steady_state(P, c, f, newton_max_steps=1)))
VALUE_FIELDS = ("modulus_ratio", "storage", "loss", "tan_delta", "m_hat", "dissipation")


def test_failures_are_flagged_not_nan():
    ss = FAIL_MAXSTEPS(B_COND, B_F)
    assert np.all(np.asarray(ss.result) == Result.MAX_STEPS)
    for name in VALUE_FIELDS:
        assert np.all(np.isfinite(getattr(ss, name)))
    with pytest.raises(SolveError, match="max_steps") as err:
        check_result(ss)
    assert "p=0.071 MPa" in str(err.value) and "f=0.0001" in str(err.value)
    ss = FAIL_NEWTON(B_COND, B_F)  # one Newton step cannot reach 1e-6 on the nonlinear points
    assert np.any(np.asarray(ss.result) == Result.ROOT_FAILED)
    assert np.all(np.isfinite(ss.modulus_ratio))
    with pytest.raises(SolveError, match="Newton"):
        check_result(ss)
    assert "max_steps" in describe_result(Result.MAX_STEPS)


@pytest.mark.long  # compiles a gradient through the shooting solve (~30 s cold); make test checks the flags and values
def test_failed_solve_has_finite_values_and_gradient():
    (_, ss), grad = FAIL_MAXSTEPS_GRAD(P, B_COND, B_F)
    assert np.all(np.asarray(ss.result) == Result.MAX_STEPS)
    for name in VALUE_FIELDS:
        assert np.all(np.isfinite(getattr(ss, name)))
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(grad))


# ----------------------------------------------------------------------------- stiff-safe form and batches
def test_form_selection():
    """form="auto" takes the deviation form exactly for the nonlinear element shooting on an implicit solver (the
    stiff regime), for either drive. The stress-driven form's values are checked against an independent solver in
    tests/test_stiff_element.py, and the form itself against the standard element in
    tests/test_element_table.py::test_deviation_form_equals_standard_element; the strain-driven form's in
    tests/test_strain_deviation.py."""
    resolve = stzjax.solve.resolve_form
    stiff = stzjax.solve.resolve_config(stzjax.SolverConfig(solver=stzjax.solve.default_solver("stiff", 1e-10)))
    nonstiff = stzjax.solve.resolve_config(stzjax.SolverConfig())
    assert resolve("auto", "nonlinear", "stress", stiff) == "deviation"
    assert resolve("auto", "nonlinear", "stress", nonstiff) == "standard"
    assert resolve("auto", "linear", "stress", stiff) == "standard"
    assert resolve("auto", "nonlinear", "strain", stiff) == "deviation"
    assert resolve("auto", "nonlinear", "strain", nonstiff) == "standard"
    assert resolve("auto", "nonlinear", "stress", stiff.replace(method="transient")) == "standard"
    assert resolve("standard", "nonlinear", "stress", stiff) == "standard"
    assert resolve("deviation", "nonlinear", "stress", nonstiff) == "deviation"


def test_deviation_form_refused_where_it_does_not_exist():
    cond = make_cond("S", 0.141e6, 3.0)
    with pytest.raises(ValueError, match="deviation.*nonlinear element"):
        steady_state(P, cond, jnp.asarray(1e-5), kind="linear", form="deviation")
    with pytest.raises(ValueError, match="unknown form"):
        steady_state(P, cond, jnp.asarray(1e-5), form="fast")


@pytest.mark.long  # compiles a batch on two solvers (~30 s on a cold JAX cache): `make examples` (CI)
def test_batch_sorted_by_stiffness_matches_single_solves():
    """steady_state_batch reorders the points by stiffness and solves each regime on its own solver;
    the answer must come back in the caller's order and equal the single solves (which choose their
    solver alone). Mixed batch: a nonstiff point, a stiff one (stiffness ~1e5, deviation form) and a
    repeated point, in an order that the sort changes."""
    conds = [make_cond("S", 0.141e6, 3.0), make_cond("S", 0.071e6, 3e3), make_cond("S", 0.141e6, 3.0),
             make_cond("S", 0.141e6, 3.0)]
    fs = jnp.array([1e-4, 1e-4, 1e-6, 1e-5])
    ratios = [float(stzjax.element.stiffness_ratio(P, c, fi)) for c, fi in zip(conds, fs)]
    assert ratios[1] > 1e4 > 1e2 > max(ratios[0], ratios[2], ratios[3]), ratios
    # batch_size 2: the three nonstiff points run as two chunks of width 2 (the second padded), the stiff one
    # as a chunk of width 1
    batch = stzjax.solve.steady_state_batch(P, stack(conds), fs, batch_size=2)
    assert batch.modulus_ratio.shape == (4,)
    for i, (c, fi) in enumerate(zip(conds, fs)):
        one = steady_state(P, c, fi)
        assert int(one.result) == 0 and int(batch.result[i]) == 0
        # the same solver and tolerances: agreement is to the last Newton correction (achieved 0.39 of this
        # tolerance at the worst point; 2.6x margin)
        for k in ("modulus_ratio", "loss", "m_hat"):
            assert float(getattr(batch, k)[i]) == pytest.approx(float(getattr(one, k)), rel=1e-12, abs=1e-15), (i, k)
