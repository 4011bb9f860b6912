"""Scenes: the curves drawn are the model at the dataset's conditions, and the PNG is written."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import closed_form as cf
from stzjax import forward
from stzjax.data import load_dataset, reconstructed_path
from stzjax.params import STZParams, reconstructed_alpha
from stzjax.scenes import softening

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_scenes")


@pytest.fixture(scope="module")
def dataset():
    return load_dataset(reconstructed_path())


def test_softening_scene_curves_match_data_within_noise(dataset):
    scene = softening.compute(dataset, f_grid=np.unique(dataset.softening.f_hat))
    soft = dataset.softening
    grid_col = np.searchsorted(scene.f_grid, soft.f_hat)
    model = scene.closed[soft.cond_idx, grid_col]
    z = (soft.value - model) / soft.sigma
    # The shipped points are the same model plus N(0, sigma): chi^2 / n must be ~1. Statistical (the shipped, seeded
    # noise): achieved 1.08. Over noise seeds 0-19 (benchmarks/results/statistical_margins.json, "scene") chi^2 / n
    # has mean 0.951 and sd 0.099 (range 0.78-1.11), so the band 0.6-1.5 leaves 3.5 sd below, 5.5 above (0.7 left 2.5)
    assert 0.6 < np.mean(z**2) < 1.5
    # The scene uses the reconstruction's alpha(p) at each condition's pressure. Achieved 0 (the same function);
    # tol 1e-13 (floor; was 1e-12)
    np.testing.assert_allclose(scene.alpha, reconstructed_alpha(dataset.conditions.p), rtol=1e-13)
    # Where the rule keeps the closed form, the curve is the closed form; elsewhere the element's.
    keep = ~scene.nonlinear
    np.testing.assert_array_equal(scene.curves[keep], scene.closed[keep])
    assert scene.nonlinear.any() and keep.any()
    k, j = np.argwhere(scene.nonlinear)[-1]
    cond = jax.tree_util.tree_map(lambda x: x[k], dataset.make_conditions(reconstructed_alpha(dataset.pressures)))
    ref = forward.element_observables(STZParams(), cond, jnp.asarray(scene.f_grid[j]))
    # achieved 0 (the same element solve); tol 1e-11 (was 1e-9): were the scene's solve batched differently, its steps
    # could differ from a single solve's (up to 8e-12 relative in test_element's batch test)
    assert scene.curves[k, j] == pytest.approx(float(ref.softening), rel=1e-11)
    fig = softening.plot(scene)
    assert len(fig.axes) == 2 and fig.axes[0].get_xscale() == "log"


@pytest.mark.long  # a second scene compile (~20 s cold); the scene's curves are checked against data above
def test_softening_scene_follows_given_parameters(dataset):
    params = STZParams(chi1_S=0.03, chi1_P=0.01)
    f = np.array([1e-5, 1e-4])
    scene = softening.compute(dataset, params, f_grid=f)
    conds = dataset.make_conditions(reconstructed_alpha(dataset.pressures))
    for k in range(len(dataset.conditions.p)):
        one = type(conds)(**{n: getattr(conds, n)[k] for n in ("is_p", "p", "modulus0", "omega", "alpha", "rho", "L")})
        # achieved 7.4e-15 (batched vs single evaluation); tol 1e-13 (13x; was 1e-12)
        np.testing.assert_allclose(scene.closed[k], cf.softening(params, one, f), rtol=1e-13)


@pytest.mark.long  # two element kinds' solves of its own (~30 s cold): `make examples` (CI), not `make test`
def test_compaction_scene_draws_the_element_kinds_asked_for(dataset):
    """compaction.compute(kinds=...): each element kind's curves are that element's steady state at the dataset's
    conditions (a single solve agrees; the linear element's is the closed form), the nonlinear element's m_hat
    stays below 1 where the closed form's linear m_hat passes it, the old spelling nonlinear=False is the closed form
    alone, and an unknown kind is refused."""
    from stzjax.scenes import compaction

    f = np.array([1e-6, 1e-4])
    scene = compaction.compute(dataset, f_grid=f, kinds=("nonlinear", "linear"))
    assert set(scene.elements) == {"nonlinear", "linear"} and scene.nonlinear is scene.elements["nonlinear"]
    conds = dataset.make_conditions(reconstructed_alpha(dataset.pressures))
    k = int(scene.rows[-1])
    cond = jax.tree_util.tree_map(lambda x: x[k], conds)
    for kind in ("nonlinear", "linear"):
        ref = forward.element_observables(STZParams(), cond, jnp.asarray(f[-1]), kind=kind)
        # the same solve, batched: achieved 2.2e-16; tol 1e-11 (test_element's batch test: up to 8e-12 relative)
        assert scene.elements[kind]["compaction"][-1, -1] == pytest.approx(float(ref.compaction), rel=1e-11)
    # the linear element's steady state is the closed form (MODEL.md's identity): achieved 6.8e-12 relative (m_hat
    # 5.3e-12); tol 1e-9, 10x the element solver's rtol (orbit.DEFAULT_RTOL)
    np.testing.assert_allclose(scene.elements["linear"]["compaction"], scene.closed["compaction"], rtol=1e-9)
    np.testing.assert_allclose(scene.elements["linear"]["m_hat"], scene.closed["m_hat"], rtol=1e-9)
    assert np.all(scene.nonlinear["m_hat"] < 1.0)
    assert np.any(scene.closed["m_hat"] > 1.0)
    assert compaction.compute(dataset, f_grid=f, nonlinear=False).elements == {}
    with pytest.raises(ValueError, match="element kind 'closed'.*nonlinear, linear"):
        compaction.compute(dataset, f_grid=f, kinds=("closed",))
    fig = compaction.plot(scene)
    labels = [t.get_text() for t in fig.axes[len(scene.rows)].get_legend().get_texts()]  # first m_hat panel
    assert "nonlinear element" in labels and "linear element" in labels
