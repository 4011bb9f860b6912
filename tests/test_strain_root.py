"""element_table.strain_steady_state: the stress-driven table at the stress whose first-harmonic strain is f (issue
25's candidate for f as a strain amplitude), against the independent scipy element (tests/independent_element.py),
the linear limit, finite differences and its result codes."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import independent_element as ref
from helpers import assert_grad_matches_central_differences
from stzjax import closed_form as cf
from stzjax import element_table as et
from stzjax.params import STZParams, reconstructed_condition
from stzjax.results import Result

PARAMS = STZParams()


#: the strongest drive in make test; two more in make examples (each a scipy reference, seconds)
@pytest.mark.parametrize("wave,p,f", [("S", 0.071e6, 1e-4), pytest.param("P", 0.566e6, 1e-4, marks=pytest.mark.long),
                                      pytest.param("S", 0.141e6, 3e-5, marks=pytest.mark.long)])
def test_root_stress_gives_the_strain_in_the_independent_element(wave, p, f):
    """At the table's root stress u modulus0 the independent element (scipy BDF, its own equations), driven by that
    stress at compactivity chi(f), has first-harmonic strain amplitude u |modulus0 J_1| = f."""
    cond = reconstructed_condition(wave, p)
    ss = et.strain_steady_state(PARAMS, cond, jnp.asarray(f))
    assert int(ss.result) == Result.OK
    u = float(ss.x_hat) * float(cf.chi(PARAMS, cond, f)) / (float(cf.omega_stz(PARAMS, cond)) * float(cond.modulus0))
    assert abs(u / f - 1) > 0.03  # not today's convention (stress modulus0 f): u / f is 0.74-0.96 at these points
    co = ref.coefficients(PARAMS, cond, f)  # chi(f); rescaled to the stress amplitude u modulus0 (K = ... / u)
    co = dataclasses.replace(co, x_hat=co.x_hat * u / f, r0=co.r0 * u / f, K=co.K * f / u)
    obs = ref.observables(co)
    jp = 1.0 / obs["modulus_ratio"]
    strain = u * math.hypot(jp, obs["tan_delta"] * jp)
    # the table's accuracy in L (5e-5, test_element_table.L_TOL) times the plastic share of J' (<= 0.6 here) bounds
    # the strain's error by ~3e-5 relative; achieved <= 3.3e-7; tol 1e-5
    assert strain == pytest.approx(f, rel=1e-5)
    # and the table's own softening at that stress is the reference's: achieved <= 3.9e-6 relative; tol 4e-5
    assert float(ss.softening) == pytest.approx(obs["softening"], rel=4e-5)


def test_small_strain_is_the_linear_element():
    """f -> 0: the root stress is the linear |mu*| f (stress_amplitude_for_strain) and the observables are the stress
    table's at the same small drive."""
    cond = reconstructed_condition("P", 0.283e6)
    f = jnp.asarray([1e-9, 1e-8])
    ss = et.strain_steady_state(PARAMS, cond, f)
    assert np.all(np.asarray(ss.result) == Result.OK)
    xh_lin = cf.omega_stz(PARAMS, cond) * cf.stress_amplitude_for_strain(PARAMS, cond, f) / cf.chi(PARAMS, cond, f)
    # the nonlinear correction is O(x_hat^2) ~ 1e-8 relative at f = 1e-8; tol 1e-6
    np.testing.assert_allclose(np.asarray(ss.x_hat), np.asarray(xh_lin), rtol=1e-6)
    st = et.steady_state(PARAMS, cond, f)
    np.testing.assert_allclose(np.asarray(ss.softening), np.asarray(st.softening), rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(np.asarray(ss.tan_delta), np.asarray(st.tan_delta), rtol=1e-6)


def test_root_gradient_matches_finite_differences():
    """The gradient through the root is the implicit function theorem's (one differentiable Newton step)."""
    cond = reconstructed_condition("S", 0.141e6)
    f = jnp.asarray([3e-6, 3e-5, 8e-5])

    def soft(theta):
        p = STZParams(chi0=theta[0], chi1_S=theta[1])
        c = eqx.tree_at(lambda c: c.alpha, cond, theta[2])
        ss = et.strain_steady_state(p, c, f)
        return jnp.sum(ss.softening * jnp.array([1.0, 2.0, 3.0])) + jnp.sum(ss.tan_delta)

    # central differences at h = 1e-6 relative: truncation ~1e-12, round-off ~eps |soft| / h; tol as the stress
    # table's gradient test, loosened 10x for the root's convergence (1e-10 relative in the stress)
    assert_grad_matches_central_differences(soft, jnp.asarray([0.065, 0.02, float(cond.alpha)]), rtol=2e-8,
                                            atol_times_h=5e-14)


def test_result_codes(monkeypatch):
    """Outside the table (the root stress beyond x_hat 14): OUTSIDE_TABLE; a root that did not converge (no Newton
    iteration allowed) or a fold (a slope bound above every slope): NO_DRIVE_ROOT; finite values always."""
    cond = reconstructed_condition("P", 0.071e6)
    f = jnp.asarray([1e-5, 1e-3])
    ss = et.strain_steady_state(PARAMS, cond, f)
    assert np.asarray(ss.result).tolist() == [Result.OK, Result.OUTSIDE_TABLE]
    assert np.all(np.isfinite(np.asarray(ss.softening)))
    monkeypatch.setattr(et, "STRAIN_ROOT_ITERATIONS", 0)
    assert int(et.strain_steady_state(PARAMS, cond, jnp.asarray(1e-4)).result) == Result.NO_DRIVE_ROOT
    monkeypatch.setattr(et, "STRAIN_ROOT_ITERATIONS", 8)
    monkeypatch.setattr(et, "STRAIN_ROOT_MIN_SLOPE", 1e3)
    bad = et.strain_steady_state(PARAMS, cond, jnp.asarray(1e-5))
    assert int(bad.result) == Result.NO_DRIVE_ROOT and np.isfinite(float(bad.softening))
    assert "strain" in Result.NO_DRIVE_ROOT.message
