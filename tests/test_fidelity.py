"""The fidelity rule's promise: where choose_model keeps the closed form, its error against the
nonlinear element is within the tolerance. Checked at random points, independent of the points
the table was built from."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import fidelity
from stzjax.params import Condition, STZParams, fundamental_omega, reconstructed_v0

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_fidelity")

PARAMS = STZParams()
N = 48


@pytest.fixture(scope="module")
def random_points():
    rng = np.random.default_rng(2024)
    waves = rng.choice(["S", "P"], N)
    p = 10 ** rng.uniform(np.log10(0.05e6), np.log10(3e6), N)
    aw = 10 ** rng.uniform(np.log10(0.05), np.log10(30), N)
    f = 10 ** rng.uniform(-7, -4, N)
    v0 = np.where(waves == "P", reconstructed_v0("P", p), reconstructed_v0("S", p))
    omega = np.asarray(fundamental_omega(v0))
    cond = Condition(is_p=jnp.asarray((waves == "P") * 1.0), p=jnp.asarray(p), modulus0=jnp.asarray(2400 * v0**2),
                     omega=jnp.asarray(omega), alpha=jnp.asarray(aw * omega), rho=jnp.full(N, 2400.0),
                     L=jnp.full(N, 0.0185))
    err = jax.jit(jax.vmap(fidelity.closed_form_errors, (None, 0, 0)))(PARAMS, cond, jnp.asarray(f))
    bounds = jax.vmap(fidelity.error_bounds, (None, 0, 0))(PARAMS, cond, jnp.asarray(f))
    return cond, jnp.asarray(f), {k: np.asarray(v) for k, v in err.items()}, {k: np.asarray(v) for k, v in bounds.items()}


def test_bounds_hold_where_finite(random_points):
    _, _, err, bounds = random_points
    ok = err["result"] == 0
    assert ok.all(), "nonlinear reference failed at a random point"
    finite = np.isfinite(bounds["softening"])
    assert finite.sum() >= N // 3, "too few points inside x_hat <= 1 to test the bound"
    for name in ("softening", "m_hat", "compaction"):
        assert np.all(err[name][finite] <= bounds[name][finite]), name


@pytest.mark.parametrize("tol", [{"softening": 2e-3, "compaction": 2e-6}, {"softening": 1e-5, "compaction": 1e-9}])
def test_choose_model_meets_tolerance(random_points, tol):
    cond, f, err, _ = random_points
    use_nl = np.asarray(jax.vmap(lambda c, fi: fidelity.needs_nonlinear(PARAMS, c, fi, tol), (0, 0))(cond, f))
    closed = ~use_nl
    assert 0 < closed.sum() < N, "the rule should keep the closed form at some points and not at others"
    for name in ("softening", "compaction"):
        assert np.all(err[name][closed] <= tol[name]), name
    # The nonlinear element is its own reference: its error is 0 <= tol where it is chosen.
    one = jax.tree_util.tree_map(lambda x: x[:1], cond)
    assert fidelity.choose_model(PARAMS, one, f[:1] * 0 + 1e-4, 1e-12) == "nonlinear"
    assert fidelity.choose_model(PARAMS, one, f[:1] * 0 + 1e-12, 1e-3) == "closed"


def test_unknown_observable_is_rejected(random_points):
    cond, f, _, _ = random_points
    with pytest.raises(ValueError, match="unknown observable"):
        fidelity.needs_nonlinear(PARAMS, cond, f, 1e-3, observables=("tan_delta",))
