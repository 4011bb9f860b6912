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


#: the default (strain) drive in make test; the stress drive, the table's build convention, in make examples
@pytest.fixture(scope="module", params=["strain", pytest.param("stress", marks=pytest.mark.long)])
def random_points(request):
    """(cond, f, errors, bounds) at N random points, in each drive convention: the table's G were measured with the
    stress drive, and the strain drive's bound is taken at the closed form's stress |mu*| f (fidelity.error_bounds),
    so the promise is checked against the strain-controlled element as well."""
    drive = request.param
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
    errors = jax.jit(jax.vmap(lambda c, fi: fidelity.closed_form_errors(PARAMS, c, fi, drive)))
    err = errors(cond, jnp.asarray(f))
    bounds = jax.vmap(lambda c, fi: fidelity.error_bounds(PARAMS, c, fi, drive))(cond, jnp.asarray(f))
    return (cond, jnp.asarray(f), {k: np.asarray(v) for k, v in err.items()},
            {k: np.asarray(v) for k, v in bounds.items()}, drive)


def test_bounds_hold_where_finite(random_points):
    _, _, err, bounds, _ = random_points
    ok = err["result"] == 0
    assert ok.all(), "nonlinear reference failed at a random point"
    finite = np.isfinite(bounds["softening"])
    assert finite.sum() >= N // 3, "too few points inside x_hat <= 1 to test the bound"
    # bounds from theory (the rule's O(x_hat^2) bounds with their safety factor), not tolerances: achieved worst
    # error / bound 0.78 (softening), 0.79 (m_hat), 0.79 (compaction)
    for name in ("softening", "m_hat", "compaction"):
        assert np.all(err[name][finite] <= bounds[name][finite]), name


@pytest.mark.parametrize("tol", [{"softening": 2e-3, "compaction": 2e-6}, {"softening": 1e-5, "compaction": 1e-9}])
def test_choose_model_meets_tolerance(random_points, tol):
    cond, f, err, _, drive = random_points
    use_nl = np.asarray(jax.vmap(lambda c, fi: fidelity.needs_nonlinear(PARAMS, c, fi, tol, drive=drive), (0, 0))(cond, f))
    closed = ~use_nl
    assert 0 < closed.sum() < N, "the rule should keep the closed form at some points and not at others"
    # the rule's promise is the tolerance: achieved worst error / tol 0.43 and 0.36 (softening at 2e-3 and 1e-5), 0.04
    # and 0.002 (compaction at 2e-6 and 1e-9)
    for name in ("softening", "compaction"):
        assert np.all(err[name][closed] <= tol[name]), name
    # The nonlinear element is its own reference: its error is 0 <= tol where it is chosen.
    one = jax.tree_util.tree_map(lambda x: x[:1], cond)
    assert fidelity.choose_model(PARAMS, one, f[:1] * 0 + 1e-4, 1e-12) == "nonlinear"
    assert fidelity.choose_model(PARAMS, one, f[:1] * 0 + 1e-12, 1e-3) == "closed"


def test_unknown_observable_is_rejected(random_points):
    cond, f, _, _, _ = random_points
    with pytest.raises(ValueError, match="unknown observable"):
        fidelity.needs_nonlinear(PARAMS, cond, f, 1e-3, observables=("tan_delta",))


def test_table_fingerprint_is_the_code_s():
    """Staleness: fidelity_table.json records fidelity.fidelity_fingerprint() of the code that built it (the element's
    vector field, the closed form, the settings)."""
    tab = fidelity.load_fidelity_table()
    assert tab.get("fingerprint") == fidelity.fidelity_fingerprint(), (
        "stzjax/fidelity_table.json was made by other code than this (its fingerprint differs): rebuild it with "
        "`python benchmarks/fidelity_map.py --write-table`")


@pytest.mark.long  # 64 direct element solves (~20 s cold): `make examples` (CI); the fingerprint above is make test's
def test_table_matches_the_code_that_made_it():
    """One node's G, recomputed here as benchmarks/fidelity_map.py computes it (2 waves x 4 pressures x 8 drives, each
    a direct element solve), equals the value fidelity_table.json stores."""
    import math

    tab = fidelity.load_fidelity_table()
    from fidelity_map import batch_conditions

    from stzjax import closed_form as cf

    node = 8
    la = float(tab["log10_alpha_over_omega"][node])
    rows = [(w, p) for w in ("S", "P") for p in tab["pressures_Pa"]]
    waves, ps, fs = [], [], []
    for w, p in rows:
        c1 = jax.tree_util.tree_map(lambda x: x[0], batch_conditions(np.array([w]), np.array([p]),
                                                                      alpha_over_omega=np.array([10**la])))
        x_per_f = float(cf.x_hat(PARAMS, c1, 1e-9, drive="stress")) / 1e-9
        for x in np.geomspace(1e-3, 1.0, 8):
            waves.append(w), ps.append(p), fs.append(x / x_per_f)
    cond = batch_conditions(np.array(waves), np.array(ps), alpha_over_omega=np.full(len(ps), 10**la))
    err = {k: np.asarray(v) for k, v in
           jax.jit(jax.vmap(fidelity.closed_form_errors, (None, 0, 0)))(PARAMS, cond, jnp.asarray(fs)).items()}
    assert np.all(err["result"] == 0)
    x = err["x_hat"]
    g_s = float(np.max(err["softening"] / (err["kappa"] * x**2)))
    g_m = float(np.max(err["m_hat_rel"] / x**2))
    # achieved: G_s 1.8e-4, G_m 4.8e-9 relative to the stored values (the closed form's error is a difference of
    # nearly equal numbers, so solver-level changes since the build show at this level); 1e-3 is far inside the
    # SAFETY margin (25 %) the rule adds to G, and a changed equation moves G by far more
    assert math.isclose(g_s, tab["g_softening"][node], rel_tol=1e-3), (g_s, tab["g_softening"][node])
    assert math.isclose(g_m, tab["g_m_hat"][node], rel_tol=1e-7), (g_m, tab["g_m_hat"][node])


def test_auto_rule_is_one_method_of_forward(random_points):
    """auto's rule lives in Forward.element_mask: it equals fidelity.needs_nonlinear point by point; an auto Forward
    with tolerances only evaluates exactly as the one with its mask fixed there (Forward.at), refuses traced inputs
    with advice, and the other models' masks are constant."""
    from stzjax.forward import make_forward

    cond, f, _, _, drive = random_points
    tol = {"softening": 2e-3, "compaction": 2e-6}
    rule = make_forward("auto", tol=tol, drive=drive)
    mask = np.asarray(rule.element_mask(PARAMS, cond, f))
    expect = np.asarray(jax.vmap(lambda c, fi: fidelity.needs_nonlinear(PARAMS, c, fi, tol, drive=drive))(cond, f))
    np.testing.assert_array_equal(mask, expect)
    assert 0 < mask.sum() < N
    fixed = rule.at(PARAMS, cond, f)
    np.testing.assert_array_equal(fixed.use_nonlinear, mask)
    a, b = rule(PARAMS, cond, f), fixed(PARAMS, cond, f)
    np.testing.assert_array_equal(np.asarray(a.softening), np.asarray(b.softening))
    with pytest.raises(ValueError, match="fix the mask first"):
        jax.jit(rule.__call__)(PARAMS, cond, f)
    assert not np.asarray(make_forward("closed").element_mask(PARAMS, cond, f)).any()
    assert np.asarray(make_forward("nonlinear").element_mask(PARAMS, cond, f)).all()
    with pytest.raises(ValueError, match="only meaningful with model 'auto'"):
        make_forward("closed", tol=1e-3)
