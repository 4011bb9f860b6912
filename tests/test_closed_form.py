"""Closed-form identities of MODEL.md section 3, against independent numpy/scipy computations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import stzjax
from stzjax import closed_form as cf
from stzjax.params import RECON_PRESSURES_MPA, STZParams, reconstructed_condition

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_closed_form")

PARAMS = STZParams()
RNG = np.random.default_rng(7)


def random_conditions(n):
    """n random (wave, p, alpha, f) spanning the experiment's ranges and alpha/w in [0.05, 30]."""
    out = []
    for _ in range(n):
        wave = "S" if RNG.random() < 0.5 else "P"
        p = 10 ** RNG.uniform(np.log10(0.05e6), np.log10(3e6))
        cond = reconstructed_condition(wave, p)
        alpha = float(cond.omega) * 10 ** RNG.uniform(np.log10(0.05), np.log10(30))
        cond = reconstructed_condition(wave, p, alpha=alpha)
        f = 10 ** RNG.uniform(-7, -4)
        out.append((wave, cond, f))
    return out


CASES = random_conditions(24)


def numpy_beta(params, wave, p, modulus0, alpha, f):
    """Independent transcription of Eq. 10 / S3 and beta_s, beta_p (no shared code)."""
    is_p = wave == "P"
    c_f = math.sqrt(3) if is_p else 1.0
    c_k = math.sqrt(3) if is_p else 2.0
    chi1 = params.chi1_P if is_p else params.chi1_S
    p0 = 10.0**params.log10_p0
    chi = params.chi0 + chi1 * np.tanh((p0 / p) ** (1 / 6) * f / c_f)
    omega = params.eps0 / (params.epsZ * p)
    return alpha * (1 + c_k * modulus0 * params.eps0 * omega * np.exp(-1 / chi) / chi), chi, omega


@pytest.mark.parametrize("case", range(24))
def test_argmax_of_response_is_the_closed_form_speed(case):
    wave, cond, f = CASES[case]
    v0 = float(cond.v0)

    def neg_log_abs_a(v):
        return -float(jnp.log(jnp.abs(cf.response(PARAMS, cond, f, v))))

    # |A(v)| has a single maximum below v0 (softening): bracket it generously.
    res = minimize_scalar(neg_log_abs_a, bounds=(0.3 * v0, 1.2 * v0), method="bounded",
                          options={"xatol": 1e-13 * v0, "maxiter": 500})
    v_closed = float(cf.wave_speed(PARAMS, cond, f))
    # achieved 6.7e-9 (the argmax of a smooth maximum is found to ~sqrt(eps)); tol 5e-8 (7x)
    assert res.x == pytest.approx(v_closed, rel=5e-8)



def test_p_wave_uses_sqrt3_in_both_places():
    for wave, cond, f in CASES:
        b_ref, chi_ref, _ = numpy_beta(PARAMS, wave, float(cond.p), float(cond.modulus0), float(cond.alpha), f)
        # achieved 2.0e-16 (chi) and 5.7e-16 (beta): rounding. tol 1e-13, the floor used for closed-form identities
        # in these tests (~500 ulp: exp(-1/chi) turns an ulp of chi into ~15 ulp, and numpy's and XLA's exp/tanh differ)
        assert float(cf.chi(PARAMS, cond, f)) == pytest.approx(chi_ref, rel=1e-13)
        assert float(cf.beta(PARAMS, cond, f)) == pytest.approx(b_ref, rel=1e-13)
    # The P variant differs from S exactly by sqrt3/2 in kappa and by f/sqrt3 in chi.
    p = 0.141e6
    cs = reconstructed_condition("S", p)
    cp = stzjax.make_condition("P", p, alpha=float(cs.alpha), modulus0=float(cs.modulus0), omega=float(cs.omega))
    f = 3e-5
    # achieved 1.7e-15 (chi - chi0 is ~1/4 of chi: rounding); tol 1e-13 (floor)
    assert float(cf.chi(PARAMS, cp, f)) - PARAMS.chi0 == pytest.approx(
        PARAMS.chi1_P / PARAMS.chi1_S * (float(cf.chi(PARAMS, cs, f / math.sqrt(3))) - PARAMS.chi0), rel=1e-13)
    chi_v = 0.07
    # achieved 1.8e-16; tol 1e-13 (floor)
    assert float(cf.kappa_of_chi(PARAMS, cp, chi_v)) == pytest.approx(
        math.sqrt(3) / 2 * float(cf.kappa_of_chi(PARAMS, cs, chi_v)), rel=1e-13)


def test_modulus_ratio_is_inverse_in_phase_compliance_and_storage_loss():
    for _, cond, f in CASES:
        mu = complex(cf.complex_modulus(PARAMS, cond, f))
        m0 = float(cond.modulus0)
        # achieved 3.6e-16; tol 1e-13 (floor)
        assert float(cf.modulus_ratio(PARAMS, cond, f)) == pytest.approx(1 / (m0 * (1 / mu).real), rel=1e-13)
        a, w, b = float(cond.alpha), float(cond.omega), float(cf.beta(PARAMS, cond, f))
        store, loss = (float(x) for x in cf.storage_loss(PARAMS, cond, f))
        # achieved 3.2e-16 (storage), 1.9e-14 (loss: b - a cancels where the STZ term is small); tol 1e-13 (floor; 5x)
        assert store == pytest.approx(m0 * (a * b + w**2) / (b**2 + w**2), rel=1e-13)
        assert loss == pytest.approx(m0 * w * (b - a) / (b**2 + w**2), rel=1e-13)
        assert loss >= 0.0


def test_small_chi_limit_gives_unperturbed_modulus():
    cold = STZParams(chi0=0.01, chi1_S=0.0, chi1_P=0.0)
    for _, cond, f in CASES:
        # achieved 0 (both): the STZ term is ~1e-38 relative at chi = 0.01, below rounding; tol 1e-13 (floor)
        assert float(cf.beta(cold, cond, f)) == pytest.approx(float(cond.alpha), rel=1e-13)
        assert float(cf.modulus_ratio(cold, cond, f)) == pytest.approx(1.0, abs=1e-13)


def test_zero_frequency_limit_is_independent_of_alpha():
    for _, cond, f in CASES:
        k = float(cf.kappa(PARAMS, cond, f))
        for alpha in (1e2, 1e5, 1e8):
            c = stzjax.Condition(is_p=cond.is_p, p=cond.p, modulus0=cond.modulus0, omega=1e-9, alpha=alpha)
            # achieved 1.4e-16 (the departure from the limit is O((w / alpha)^2) <= 1e-22); tol 1e-13 (floor)
            assert float(cf.modulus_ratio(PARAMS, c, f)) == pytest.approx(1 / (1 + k), rel=1e-13)


def test_softening_vanishes_at_zero_drive_and_is_monotone():
    f = jnp.logspace(-10, -2, 400)
    for _, cond, _ in CASES:
        d = np.asarray(cf.softening(PARAMS, cond, f))
        # d_mu/mu is linear in f near 0 (tanh), so it vanishes like f.
        tiny = np.asarray(cf.softening(PARAMS, cond, jnp.array([1e-14, 1e-15])))
        # |d(1e-14)| is the slope times 1e-14: at most 3.1e-11 over CASES (a magnitude, not an error; 3x below 1e-10).
        # The ratio's departure from 10: achieved 7.5e-5 (rounding of d ~ 1e-12); tol 5e-4 (7x)
        assert abs(tiny[0]) < 1e-10 and tiny[0] / tiny[1] == pytest.approx(10.0, rel=5e-4)
        assert float(cf.softening(PARAMS, cond, 0.0)) == 0.0
        # a sign test: achieved max diff 0 (never increases); 1e-15 allows a rounding-level wiggle
        assert np.all(np.diff(d) <= 1e-15), "softening must be non-increasing in f"
        # Same quantity as the naive ratio of moduli, without its cancellation. The naive ratio carries an absolute
        # rounding of a few ulp of 1: achieved 5.5e-16 absolute (atol is what binds); atol 5e-15 (9x; was 1e-15,
        # 1.8x). rtol 1e-12: the largest |d| agree to ~1e-14 relative (not binding)
        naive = cf.modulus_ratio(PARAMS, cond, f) / cf.modulus_ratio(PARAMS, cond, 0.0) - 1
        np.testing.assert_allclose(d, naive, rtol=1e-12, atol=5e-15)


@pytest.mark.parametrize("drive", ["strain", "stress"])
def test_compaction_matches_eq11_and_m_hat_formula(drive):
    for wave, cond, f in CASES:
        beta_f, chi_f, om = numpy_beta(PARAMS, wave, float(cond.p), float(cond.modulus0), float(cond.alpha), f)
        _, chi_0, _ = numpy_beta(PARAMS, wave, float(cond.p), float(cond.modulus0), float(cond.alpha), 0.0)
        a, w = float(cond.alpha), float(cond.omega)
        # the stress amplitude: modulus0 f (stress drive), or |mu*| f, mu* = modulus0 (a - i w) / (beta - i w)
        ratio = 1.0 if drive == "stress" else abs((a - 1j * w) / (beta_f - 1j * w))
        m_hat = a * om * float(cond.modulus0) * ratio * f / (chi_f * math.hypot(a, w))
        # achieved 3.6e-16; tol 1e-13 (floor)
        assert float(cf.m_hat_linear(PARAMS, cond, f, drive)) == pytest.approx(m_hat, rel=1e-13)

        def vol(chi, m):
            lam = 2 * np.exp(-1 / chi)
            return 1 + lam * PARAMS.epsZ - lam**2 / 2 * (1 + m**2) * PARAMS.epsM

        ref = vol(chi_f, m_hat) / vol(chi_0, 0.0) - 1
        # the reference's ratio - 1 rounds to ~1 ulp of 1 (absolute): achieved 1.4e-16 absolute (2.7e-9 relative at
        # the smallest dV/V); abs 1e-15 (7x) binds for |dV/V| < 1e-6, rel 1e-9 above (was 1e-7; 0.14 of it at most)
        assert float(cf.compaction(PARAMS, cond, f, drive)) == pytest.approx(ref, rel=1e-9, abs=1e-15)


# ---- gradients against finite differences --------------------------------------------------

THETA0 = {"chi0": PARAMS.chi0, "chi1": None, "log10_p0": PARAMS.log10_p0, "epsM": PARAMS.epsM, "log_alpha": None}
STEPS = {"chi0": 1e-4, "chi1": 1e-4, "log10_p0": 1e-2, "epsM": 1e4, "log_alpha": 1e-3}


def observables(theta, base, f):
    """(softening, compaction) at f; theta's chi1 is the chi1 of base's wave."""
    params = STZParams(chi0=theta["chi0"], chi1_S=theta["chi1"], chi1_P=theta["chi1"],
                       log10_p0=theta["log10_p0"], epsM=theta["epsM"])
    cond = base
    cond = stzjax.Condition(is_p=cond.is_p, p=cond.p, modulus0=cond.modulus0, omega=cond.omega,
                            alpha=jnp.exp(theta["log_alpha"]))
    return jnp.stack([cf.softening(params, cond, f), cf.compaction(params, cond, f)])


@pytest.fixture(scope="module")
def grad_setup():
    jac = jax.jit(jax.vmap(jax.jacrev(observables), in_axes=(None, None, 0)))
    val = jax.jit(jax.vmap(observables, in_axes=(None, None, 0)))
    return jac, val


@pytest.mark.parametrize("wave", ["S", "P"])
@pytest.mark.parametrize("p_mpa", RECON_PRESSURES_MPA)
def test_grad_equals_finite_differences(grad_setup, wave, p_mpa):
    jac, val = grad_setup
    p = p_mpa * 1e6
    f = jnp.logspace(-6, -4, 9)
    theta = dict(THETA0)
    theta["chi1"] = PARAMS.chi1_S if wave == "S" else PARAMS.chi1_P
    theta["log_alpha"] = float(jnp.log(reconstructed_condition(wave, p).alpha))
    theta = {k: jnp.asarray(v, dtype=float) for k, v in theta.items()}
    base = reconstructed_condition(wave, p)
    g = jac(theta, base, f)
    for name, h in STEPS.items():
        def shifted(k):
            t = dict(theta)
            t[name] = theta[name] + k * h
            return np.asarray(val(t, base, f))

        # Fourth-order central difference: truncation O(h^4) stays far below 1e-6 relative.
        fd = ((8 * (shifted(1) - shifted(-1)) - (shifted(2) - shifted(-2))) / (12 * h)).T  # (2, n_f)
        ad = np.asarray(g[name]).T
        assert np.all(np.isfinite(ad))
        scale = np.max(np.abs(fd), axis=1, keepdims=True)
        if name == "epsM":
            assert np.all(ad[0] == 0.0), "softening must not depend on epsM"
            # dV/V is linear in epsM: the difference is exact but for rounding, eps epsM / h ~ 7e-13 relative;
            # achieved 1.3e-12; rtol 1e-11 (8x; was 1e-6)
            np.testing.assert_allclose(ad[1], fd[1], rtol=1e-11, atol=1e-12 * scale[1, 0])
        else:
            for row in range(2):  # softening, compaction: scales differ by decades
                # achieved 5.5e-8 relative (the O(h^4) truncation; 0.03 of the old rtol 1e-6, atol not needed);
                # rtol 2e-7 (4x)
                np.testing.assert_allclose(ad[row], fd[row], rtol=2e-7, atol=1e-9 * scale[row, 0])
