"""The tabulated nonlinear element (stzjax.element_table) against independent computations.

- the deviation form it is built from equals the standard element (solve.steady_state) at moderate stiffness;
- the table equals direct solves at random points of its domain, to the stated tolerance;
- in physical units it equals forward.element_observables (the standard diffrax path) on the shipped
  conditions, including the largest drives (x_hat ~ 9, stiffness ~1e4);
- limits: f -> 0 gives zero softening and the closed form; small x_hat approaches the closed form;
- outside the domain: a result code, finite values, a rejected proposal in the calibration model;
- gradients equal finite differences; grouped evaluation equals per-point evaluation.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import assert_grad_matches_central_differences
from stzjax import closed_form as cf
from stzjax import element_table as et
from stzjax import forward
from stzjax.params import STZParams, reconstructed_condition
from stzjax.results import Result
from stzjax.solve import steady_state

PARAMS = STZParams()
#: Table accuracy promised in L = log(nonlinear / linear) (README, element_table docstring): 5e-5 at random
#: points of the whole domain (the build measures the max over 400 points and stores it in table_info()).
L_TOL = 5e-5
#: solve_points' batch in these tests: one compile per solver regime shared by them, and few padded solves
SOLVE_BATCH = 16


def test_table_info_records_its_accuracy():
    info = et.table_info()
    assert tuple(info["degrees"]) == tuple(np.asarray(et.default_table().coeffs).shape[1:])
    # the promise (L_TOL) is the tolerance, not the shipped table's values: stored max_abs_error 1.9e-5 (L_m; 2.6x
    # inside), last_decade_change 7.2e-5 (L_s; 7x inside 10 L_TOL)
    assert max(info["max_abs_error"].values()) <= L_TOL, info["max_abs_error"]
    assert max(info["last_decade_change"].values()) <= 10 * L_TOL, info["last_decade_change"]


@pytest.mark.long  # both forms of the element at stiff points: make examples (CI runs both)
def test_deviation_form_equals_standard_element():
    """Two formulations (deviation state + by-parts projections vs m state + direct quadrature of gpl)
    give the same modulus ratio, loss and m_hat where both are accurate (stiffness <= ~1e3)."""
    conds = [(reconstructed_condition("S", 0.141e6), 3e-5), (reconstructed_condition("P", 0.566e6), 1e-4),
             (reconstructed_condition("S", 0.071e6, alpha=2e4), 6e-5)]
    for cond, f in conds:
        f = jnp.asarray(f)
        ss = steady_state(PARAMS, cond, f)
        la, xh, r0 = (float(v) for v in et.table_coordinates(PARAMS, cond, f))
        L = et.solve_points([la], [xh], [r0], batch=SOLVE_BATCH)[0]
        a, w = float(cond.alpha), float(cond.omega)
        kf = float(cf.kappa(PARAMS, cond, f))
        jp = 1.0 + kf * a**2 / (a**2 + w**2) * np.exp(L[0])
        jpp = kf * a * w / (a**2 + w**2) * np.exp(L[1])
        m_lin = float(cf.m_hat_linear(PARAMS, cond, f, drive="stress"))  # the stress-driven element's
        # achieved (two solves at rtol 1e-10): modulus ratio 1.3e-13, tan_delta 5.0e-12, m_hat 2.6e-12; tols 1e-12
        # (8x), 5e-11 (10x), 2e-11 (8x); were 1e-8, 1e-7, 1e-7
        np.testing.assert_allclose(1.0 / jp, float(ss.modulus_ratio), rtol=1e-12)
        np.testing.assert_allclose(jpp / jp, float(ss.tan_delta), rtol=5e-11)
        np.testing.assert_allclose(m_lin / np.sqrt(1 + m_lin**2) * np.exp(L[2]), float(ss.m_hat), rtol=2e-11)


@pytest.mark.long  # 12 direct element solves: make examples (CI runs both)
def test_table_matches_direct_solves_at_random_points():
    pts = et.random_points(12, seed=2026)  # 12 direct solves; the build checks 400 (table_info)
    ref = et.solve_points(*pts, batch=SOLVE_BATCH)
    got = np.stack([np.asarray(v) for v in et.logratios(et.default_table(), *(jnp.asarray(p) for p in pts))[:3]], 1)
    # the table's promise is the tolerance: achieved 3.2e-6 / 6.7e-6 / 4.2e-6 (L_c, L_s, L_m; 7.5x inside L_TOL)
    assert np.max(np.abs(got - ref)) <= L_TOL, np.max(np.abs(got - ref), axis=0)


@pytest.mark.long  # compiles the stiff direct solves (~40 s cold): `make examples` (CI); the table against direct
# solves in its own coordinates stays in make test (test_table_matches_direct_solves_at_random_points)
@pytest.mark.parametrize("wave", ["S", "P"])
def test_physical_observables_match_element_solves(wave):
    """Softening and m_hat on the shipped grid of drives at the lowest pressure (the most nonlinear
    points, including x_hat ~ 9 for P waves), table vs forward.element_observables, both stress-driven (the element
    the table holds; under the strain drive the ode element is strain-controlled, tests/test_drive.py)."""
    cond = reconstructed_condition(wave, 0.071e6)
    f = jnp.asarray(np.geomspace(1e-6, 1e-4, 6))
    tab = forward.observables(PARAMS, cond, f, model="nonlinear", element="table", drive="stress")
    ode = forward.observables(PARAMS, cond, f, model="nonlinear", element="ode", drive="stress")
    assert np.all(np.asarray(tab.result) == 0) and np.all(np.asarray(ode.result) == 0)
    # 5e-5 in L is 5e-5 relative in kappa r e^L; the direct solves are at rtol 1e-10. The tolerances follow the
    # table's promise, not this table's values (a rebuilt table within its promise must pass): achieved 0.0085,
    # 0.0046, 0.0015 of them (softening 8.5e-7 relative, m_hat 4.6e-7, compaction 4.6e-7)
    np.testing.assert_allclose(np.asarray(tab.softening), np.asarray(ode.softening), rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(np.asarray(tab.m_hat), np.asarray(ode.m_hat), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(tab.compaction), np.asarray(ode.compaction), rtol=3e-4, atol=1e-10)


def test_limits_small_drive():
    cond = reconstructed_condition("S", 0.283e6)
    tab0 = forward.observables(PARAMS, cond, jnp.asarray(0.0), model="nonlinear", element="table")
    assert float(tab0.softening) == 0.0
    # achieved 1.1e-16 (1 ulp); tol 1e-13 (the floor for closed-form quantities; was 1e-14)
    np.testing.assert_allclose(float(tab0.modulus_ratio), float(cf.modulus_ratio(PARAMS, cond, 0.0)), rtol=1e-13)
    # x_hat ~ 1e-3: the element is linear; the table must give the closed form to O(x_hat)
    f = jnp.asarray(1e-8)
    tab = forward.observables(PARAMS, cond, f, model="nonlinear", element="table")
    clo = forward.observables(PARAMS, cond, f, model="closed")
    # achieved: softening 5.1e-6, m_hat 7.1e-9 relative (the element's own O(x_hat^2) departure from the closed
    # form, ~1e-6 here, plus the table's fit error); tolerances 4x those
    np.testing.assert_allclose(float(tab.softening), float(clo.softening), rtol=2e-5)
    np.testing.assert_allclose(float(tab.m_hat), float(clo.m_hat), rtol=3e-8)


def test_outside_domain_is_flagged_not_nan():
    cond = reconstructed_condition("P", 0.071e6)
    f = jnp.asarray([1e-5, 3e-4, 1e-3])  # x_hat ~ 1; then x_hat ~ 26 and r0 ~ 1.3, x_hat ~ 90: outside
    ss = et.steady_state(PARAMS, cond, f)
    assert np.asarray(ss.result).tolist()[0] == 0
    assert np.all(np.asarray(ss.result)[1:] == Result.OUTSIDE_TABLE)
    assert np.all(np.isfinite(np.asarray(ss.softening))) and np.all(np.isfinite(np.asarray(ss.m_hat)))
    slow = reconstructed_condition("S", 0.141e6, alpha=10.0)  # alpha / w ~ 3e-4 < 1e-2
    assert int(et.steady_state(PARAMS, slow, jnp.asarray(1e-6)).result) == Result.OUTSIDE_TABLE


def test_outside_domain_is_a_rejected_proposal():
    from numpyro.infer.util import log_density

    from stzjax.calibration import build_spec
    from stzjax.data import load_dataset, reconstructed_path

    spec = build_spec(load_dataset(reconstructed_path()), "nonlinear", alpha_law="free")
    vals = {"chi0": 0.065, "chi1_S": 0.02, "chi1_P": 0.013, "log10_p0": 31.34, "log10_epsM": 7.28,
            "sigma_soft": 0.003, "sigma_comp": 3e-6}
    w_ref = jnp.asarray(spec.data.omega_ref)
    ok = dict(vals, alpha_lag=w_ref / 1e5)  # the free law samples the lag w_ref / alpha
    bad = dict(vals, alpha_lag=w_ref / 10.0)  # alpha / w ~ 1e-4: outside
    lp = lambda v: log_density(spec.model, (), spec.observed, v)[0]  # noqa: E731
    assert np.isfinite(float(lp(ok)))
    assert float(lp(bad)) == -np.inf


def test_gradients_match_finite_differences():
    cond = reconstructed_condition("P", 0.141e6)
    f = jnp.asarray([3e-6, 3e-5, 8e-5])

    def soft(theta):
        p = STZParams(chi0=theta[0], chi1_P=theta[1])
        c = eqx.tree_at(lambda c: c.alpha, cond, theta[2])
        ss = et.steady_state(p, c, f)
        return jnp.sum(ss.softening * jnp.array([1.0, 2.0, 3.0])) + jnp.sum(ss.m_hat)

    # the differences are at the central difference's round-off, 0.3 .. 1 eps |soft| / h (soft ~ 2; it varies
    # with the CPU): achieved 0.07 of this tolerance (14x; 3e-4 of the old rtol 1e-6, atol 1e-12 / h). atol is
    # ~10 eps |soft| / h
    assert_grad_matches_central_differences(soft, jnp.asarray([0.065, 0.013, float(cond.alpha)]), rtol=2e-9,
                                            atol_times_h=5e-15)


def test_grouped_evaluation_equals_per_point():
    """The grouped series (alpha/w contracted once per condition, points as static slices: the calibration's path)
    equals the per-point series, in values and in gradients, for unsorted and sorted groups, a group with no points,
    and a group vector only known inside jit (which takes the per-point path)."""
    conds = [reconstructed_condition(w, p) for w in "SP" for p in (0.071e6, 0.566e6)] + [
        reconstructed_condition("S", 0.283e6)]
    cond = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *conds)
    f = jnp.asarray([1e-6, 5e-5, 2e-5, 1e-4, 3e-6, 9e-5, 1e-4])

    def softening_sum(log_alpha, group):  # a scalar of every output, differentiable in each condition's alpha
        c = eqx.tree_at(lambda q: q.alpha, cond, jnp.exp(log_alpha))
        ss = et.steady_state(PARAMS, c, f, group=group)
        return jnp.sum(ss.softening) + jnp.sum(ss.tan_delta) + jnp.sum(ss.m_hat)

    log_alpha = jnp.log(cond.alpha)
    for group in (np.array([0, 0, 1, 2, 3, 3, 1]), np.array([0, 0, 1, 1, 1, 3, 3])):  # group 4 (and 2) empty
        pts = jax.tree_util.tree_map(lambda x: x[group], cond)
        a = et.steady_state(PARAMS, cond, f, group=group)
        b = et.steady_state(PARAMS, pts, f)
        traced = jax.jit(lambda g: et.steady_state(PARAMS, cond, f, group=g))(jnp.asarray(group))
        for x, y, z in zip(*(jax.tree_util.tree_leaves(v) for v in (a, b, traced))):
            # achieved <= 1 ulp-level differences (summation order); tol 1e-13 (floor)
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-13, atol=1e-16)
            np.testing.assert_allclose(np.asarray(z), np.asarray(y), rtol=1e-13, atol=1e-16)
        g_grouped = jax.jit(jax.grad(lambda la, group=group: softening_sum(la, group)))(log_alpha)  # static group
        g_points = jax.jit(jax.grad(softening_sum))(log_alpha, jnp.asarray(group))  # group traced: per point
        assert np.any(np.asarray(g_points) != 0.0)
        np.testing.assert_allclose(np.asarray(g_grouped), np.asarray(g_points), rtol=1e-12, atol=1e-18)
