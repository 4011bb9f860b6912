"""The MAP's Newton stage, the Laplace approximation and NUTS's chain health (calibration.fit, calibration.nuts) on
problems whose answers are known in closed form: cheap functions, no STZ model."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax.calibration.fit import DECREMENT_TOL, derivatives, laplace_of, newton_polish
from stzjax.calibration.nuts import FROZEN_STEP_RATIO, chain_health, pooled_inverse_mass, separate_modes


def _ill_conditioned(d=12, seed=0):
    """A rotated quadratic with curvatures 1 .. 1e8 (the spread of real posteriors) plus a quartic term, its
    minimum at x_star: (energy_flat (d,) -> (2,) [loss, 0], x_star)."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    a = jnp.asarray(q @ np.diag(np.geomspace(1.0, 1e8, d)) @ q.T)
    x_star = jnp.asarray(rng.standard_normal(d))

    def energy(x):
        r = x - x_star
        return jnp.stack([0.5 * r @ a @ r + 0.1 * jnp.sum(r**4), 0.0])

    return energy, x_star, a


def test_newton_reaches_an_ill_conditioned_mode():
    energy, x_star, a = _ill_conditioned()
    x0 = x_star + 3.0
    x, f, dec, at_mode, h = jax.jit(newton_polish(energy, 50))(x0, energy(x0)[0])
    # the criterion is in nats: it stops within DECREMENT_TOL of the minimum (0), and the decrement estimates that
    # distance (achieved: f 1.4264e-6, decrement 1.4264e-6, after 5 iterations from 4e9 nats above)
    assert bool(at_mode) and 0.0 <= float(f) < DECREMENT_TOL and float(dec) < DECREMENT_TOL
    assert abs(float(dec) - float(f)) < 1e-3 * float(f) + 1e-15
    # in every direction the distance to x* is what f allows: r^T A r / 2 <= f (achieved equality to 1e-6)
    r = x - x_star
    assert float(0.5 * r @ a @ r) <= float(f) * (1 + 1e-6) + 1e-15
    # the returned Hessian is the potential's (loss minus log-Jacobian, here 0) at the mode: the quadratic's
    np.testing.assert_allclose(np.asarray(h), np.asarray(a), rtol=1e-6, atol=1e-3)


def test_newton_at_a_saddle_is_not_a_mode():
    """f = x^2 + (y^2 - 1)^2 from y = 0: the gradient has no y component, so the decrement is 0 there, but the
    Hessian is indefinite: at_mode must be False (a restart parked on a saddle is not the MAP)."""
    def energy(v):
        return jnp.stack([v[0] ** 2 + (v[1] ** 2 - 1.0) ** 2, 0.0])

    x0 = jnp.array([0.7, 0.0])
    x, f, dec, at_mode, _ = jax.jit(newton_polish(energy, 20))(x0, energy(x0)[0])
    assert float(dec) < DECREMENT_TOL and not bool(at_mode)
    np.testing.assert_allclose(np.asarray(x), [0.0, 0.0], atol=1e-10)


def test_finite_difference_hessian_matches_exact():
    energy, x_star, _ = _ill_conditioned(d=6, seed=1)
    x = x_star + 0.3
    g, h = derivatives(energy, x)
    exact = jax.hessian(lambda z: energy(z)[0])(x)
    # central differences of the exact gradient, step 1e-5: achieved relative 3e-11 (quartic term: truncation)
    np.testing.assert_allclose(np.asarray(h[0]), np.asarray(exact), rtol=1e-8, atol=1e-8 * float(jnp.max(exact)))
    np.testing.assert_allclose(np.asarray(g[0]), np.asarray(jax.grad(lambda z: energy(z)[0])(x)), rtol=1e-14)


def test_laplace_whitens_and_reports_repairs():
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    h = q @ np.diag([2e-2, 1.0, 10.0, 1e4, 1e7]) @ q.T
    lap = laplace_of(h)
    assert not lap.repaired
    np.testing.assert_allclose(lap.whitening.T @ h @ lap.whitening, np.eye(5), atol=1e-8)
    # two inverses of a matrix of condition 1e9 agree to ~ 1e9 x eps: achieved 8e-8 relative
    np.testing.assert_allclose(lap.covariance, np.linalg.inv(h), rtol=1e-6, atol=1e-14)
    saddle = laplace_of(q @ np.diag([-3.0, 1.0, 10.0, 1e4, 1e7]) @ q.T)
    assert saddle.n_negative == 1 and saddle.n_floored == 0 and saddle.repaired
    flat = laplace_of(q @ np.diag([1e-3, 1.0, 10.0, 1e4, 1e7]) @ q.T)  # below CURVATURE_FLOOR
    assert flat.n_floored == 1 and flat.repaired and np.all(np.isfinite(flat.covariance))
    bad = laplace_of(np.full((3, 3), np.nan))
    assert not bad.finite and bad.repaired and np.array_equal(bad.covariance, np.eye(3))


def _extra(step, div, steps):
    n = 200
    return {"adapt_state.step_size": np.array([[s] * n for s in step]), "diverging": np.array([[d] * n for d in div]),
            "num_steps": np.array([[k] * n for k in steps])}


def test_chain_health_flags_each_frozen_kind():
    h = chain_health(_extra([0.3, 0.25, 2.2e-308, 0.28], [False, False, True, False], [7, 15, 1, 7]))
    assert [x["frozen"] for x in h] == [False, False, True, False]
    assert "step size" in h[2]["reason"] and "divergent" in h[2]["reason"] and "depth 1" in h[2]["reason"]
    # a step size 1e-7 of the others' with healthy-looking trees is frozen by the step-size rule alone
    h = chain_health(_extra([0.3, 0.3 * FROZEN_STEP_RATIO / 10, 0.3], [False] * 3, [7, 7, 7]))
    assert [x["frozen"] for x in h] == [False, True, False]
    assert not any(x["frozen"] for x in chain_health(_extra([0.3, 0.1, 0.5], [False] * 3, [3, 31, 7])))


@pytest.fixture(scope="module")
def gaussian_30():
    """A 30-dimensional Gaussian with sds spanning 1e-3 .. 1, rotated: the shape of a posterior with dissipation
    baselines (d >= 25) on informative data."""
    d = 30
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    cov = q @ np.diag(np.geomspace(1e-6, 1.0, d)) @ q.T
    prec = jnp.asarray(np.linalg.inv(cov))
    return d, cov, prec


def _nuts(potential, d, z0, regularize, imm=None):
    from numpyro.infer import MCMC, NUTS

    kernel = NUTS(potential_fn=potential, dense_mass=True, target_accept_prob=0.9, inverse_mass_matrix=imm,
                  regularize_mass_matrix=regularize)
    mcmc = MCMC(kernel, num_warmup=300, num_samples=100, num_chains=1, progress_bar=False)
    mcmc.run(jax.random.PRNGKey(0), init_params=z0, extra_fields=("adapt_state.step_size", "diverging", "num_steps"))
    return {k: np.asarray(v)[None] for k, v in mcmc.get_extra_fields().items()}, np.asarray(mcmc.get_samples())


@pytest.mark.long  # a study of the frozen chains' root cause: make examples (CI runs both)
def test_unregularized_metric_freezes_whitened_one_mixes(gaussian_30):
    """The root cause of the frozen chains: with the adapted covariance not regularized (the old route), the first
    25-draw window of a d = 30 posterior gives a rank-deficient covariance, and the chain freezes (step size driven
    to ~0, every draw divergent). NUTS in the whitened coordinates with numpyro's regularization does not."""
    d, cov, prec = gaussian_30
    plain = lambda x: 0.5 * x @ prec @ x  # noqa: E731
    ex, _ = _nuts(plain, d, jnp.zeros(d), regularize=False, imm=jnp.asarray(cov))
    assert chain_health({k: np.concatenate([v, v]) for k, v in ex.items()})[0]["divergent_share"] > 0.5
    w = jnp.asarray(laplace_of(np.asarray(prec)).whitening)
    white = lambda z: plain(w @ z)  # noqa: E731
    ex, z = _nuts(white, d, jnp.zeros(d), regularize=True)
    h = chain_health({k: np.concatenate([v, v]) for k, v in ex.items()})[0]
    assert not h["frozen"] and h["divergent_share"] == 0.0, h
    # whitened draws are standard normal: the sample sd of 100 draws is within 4 of its sampling sd (0.07) of 1
    assert abs(float(np.std(z)) - 1.0) < 0.15


def test_separate_modes_groups_chains_by_log_density():
    rng = np.random.default_rng(4)
    lp = np.concatenate([rng.normal(100.0, 1.0, (3, 500)), rng.normal(80.0, 1.0, (1, 500))])
    modes = separate_modes({"potential_energy": -lp})
    assert [sorted(m["chains"]) for m in modes] == [[0, 1, 2], [3]]
    assert [m["weight"] for m in modes] == [0.75, 0.25]
    one = separate_modes(
        {"potential_energy": -rng.normal(100.0, 1.0, (4, 500))})
    assert len(one) == 1


@pytest.mark.long  # two NUTS runs: make examples (CI runs both)
def test_extended_chains_continue_without_new_warmup():
    """calibration.nuts._extend (the low-ESS remedy): chains continued from their last states keep the adapted step
    size and mass matrix (no adaptation restarts, even though the first kernel's warm-up was longer than the
    continuation's), and their draws sample the same posterior (a correlated 2-d Gaussian, sds 1 and 0.01)."""
    from numpyro.infer import MCMC, NUTS

    from stzjax.calibration.nuts import EXTRA_FIELDS, _draws, _extend

    cov = np.array([[1.0, 0.0099], [0.0099, 1e-4]])
    prec = jnp.asarray(np.linalg.inv(cov))
    potential = lambda x: 0.5 * x @ prec @ x  # noqa: E731
    make_kernel = lambda: NUTS(potential_fn=potential, dense_mass=True)  # noqa: E731
    mcmc = MCMC(make_kernel(), num_warmup=400, num_samples=200, num_chains=2, chain_method="vectorized",
                progress_bar=False)
    mcmc.run(jax.random.PRNGKey(1), init_params=jnp.array([[0.5, 0.0], [-0.5, 0.0]]), extra_fields=EXTRA_FIELDS)
    z, extra, state = _draws(mcmc, 2)
    z2, extra2, state2 = _extend(make_kernel, state, z[:, -1], 600, jax.random.PRNGKey(2), "vectorized")
    assert z2.shape == (2, 600, 2)
    # the step size of every continued draw is the one warm-up adapted (dual averaging would move it at once)
    adapted = extra["adapt_state.step_size"][:, -1]
    np.testing.assert_array_equal(extra2["adapt_state.step_size"], np.repeat(adapted[:, None], 600, axis=1))
    np.testing.assert_array_equal(np.asarray(state2.adapt_state.inverse_mass_matrix),
                                  np.asarray(state.adapt_state.inverse_mass_matrix))
    # the continuation samples the Gaussian: per coordinate, |mean| within 4 Monte Carlo sd, sd within 15 % (1200
    # draws of a well-mixed NUTS chain: ESS ~ 1000, sd's relative sampling sd ~ 2 %)
    flat = z2.reshape(-1, 2)
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(flat.mean(0)) < 4 * sd / np.sqrt(600)), flat.mean(0)
    np.testing.assert_allclose(flat.std(0), sd, rtol=0.15)
    assert not np.any(extra2["diverging"])


def test_pooled_inverse_mass_estimates_the_covariance_and_is_never_singular():
    """The divergence remedy's fixed metric (calibration.nuts.pooled_inverse_mass): from 4 chains x 2000 draws of a
    correlated Gaussian, the pooled covariance (relative Frobenius error below 0.1; measured over 20 seeds
    0.008 .. 0.029); from draws constant in one direction (a chain that never moved there) still positive definite,
    its smallest eigenvalue numpyro's shrinkage 1e-3 x 5 / (n + 5); the diagonal metric is the dense one's diagonal."""
    rng = np.random.default_rng(3)
    a = rng.standard_normal((5, 5))
    cov = a @ a.T + 0.1 * np.eye(5)
    z = rng.multivariate_normal(np.zeros(5), cov, size=8000).reshape(4, 2000, 5)
    m = pooled_inverse_mass(z, dense=True)
    assert m.shape == (5, 5) and np.allclose(m, m.T)
    assert np.linalg.norm(m - cov) / np.linalg.norm(cov) < 0.1
    np.testing.assert_allclose(pooled_inverse_mass(z, dense=False), np.diag(m), rtol=1e-12)
    z[..., 2] = 0.7
    ev = np.linalg.eigvalsh(pooled_inverse_mass(z, dense=True))
    assert ev[0] == pytest.approx(1e-3 * 5 / 8005, rel=1e-6) and ev[0] > 0
