"""Calibration: bad input, gradients of the log density, MAP + NUTS parameter recovery, report files."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax.calibration import build_spec
from stzjax.calibration.spec import latent_sites
from stzjax.choices import MODELS
from stzjax.data import DataError, load_dataset, reconstructed_path, write_dataset
from stzjax.synthetic import generate_synthetic

from helpers import TRUTH_PARAMS, assert_recovers_every_parameter, recovery_truth, truth_alpha

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_calibration")



@pytest.fixture(scope="module")
def synthetic():
    return generate_synthetic(TRUTH_PARAMS, alpha_of_p=truth_alpha, seed=11)


def test_unknown_model_lists_choices():
    with pytest.raises(ValueError, match="unknown model 'implicit': choose one of closed, linear, nonlinear, auto"):
        build_spec(load_dataset(reconstructed_path()), "implicit")
    assert MODELS == ("closed", "linear", "nonlinear", "auto")


def test_unknown_alpha_law():
    with pytest.raises(ValueError, match="free, power"):
        build_spec(load_dataset(reconstructed_path()), "closed", alpha_law="linear")


def test_invalid_dataset_raises_data_error(tmp_path):
    ds = load_dataset(reconstructed_path())
    write_dataset(tmp_path / "bad", ds)
    f = tmp_path / "bad" / "softening.csv"
    lines = f.read_text().splitlines()
    lines[1] = lines[1].split(",", 1)[0] + ",not-a-number," + lines[1].split(",", 2)[2]
    f.write_text("\n".join(lines) + "\n")
    from stzjax.calibration import run_calibration

    with pytest.raises(DataError) as e:
        run_calibration(tmp_path / "bad", num_warmup=1, num_samples=1, verbose=False)
    assert "softening.csv" in str(e.value)


def _one_pressure():
    return generate_synthetic(TRUTH_PARAMS, pressures_Pa=[0.141e6], alpha_of_p=truth_alpha,
                              comp_pressures_Pa=[0.141e6], seed=3)


def test_single_pressure_needs_the_free_law():
    with pytest.raises(ValueError, match="alpha_law='power' needs softening at >= 2 pressures"):
        build_spec(_one_pressure(), alpha_law="power")


@pytest.mark.long  # compiles a MAP for its own shapes (~25 s cold): `make examples` (CI)
def test_single_pressure_fits_with_the_free_law():
    from stzjax.calibration import fit_map

    ds1 = _one_pressure()
    m = fit_map(build_spec(ds1, alpha_law="free"), n_restarts=4, num_steps=1500)
    assert np.isfinite(m.log_density) and np.shape(m.values["log10_alpha"]) == (1,)


def _grad_check(spec, seed, n_draws=2, rel=1e-6):
    from numpyro.infer import Predictive
    from numpyro.infer.util import potential_energy, unconstrain_fn

    kw = spec.observed
    sites = latent_sites(spec)
    draws = Predictive(spec.model, num_samples=n_draws, return_sites=sites)(jax.random.PRNGKey(seed))
    pe = jax.jit(lambda u: potential_energy(spec.model, (), kw, u))
    g = jax.jit(jax.grad(lambda u: potential_energy(spec.model, (), kw, u)))
    for i in range(n_draws):
        u = unconstrain_fn(spec.model, (), kw, {k: v[i] for k, v in draws.items()})
        gu = g(u)
        e0 = float(pe(u))
        assert np.isfinite(e0)
        for k in u:
            flat = np.atleast_1d(np.asarray(u[k], float))
            for j in range(flat.size):
                h = 1e-6 * max(1.0, abs(flat[j]))
                up, dn = flat.copy(), flat.copy()
                up[j] += h
                dn[j] -= h
                shp = np.shape(u[k])
                fd = (float(pe({**u, k: jnp.asarray(up.reshape(shp))})) - float(pe({**u, k: jnp.asarray(dn.reshape(shp))}))) / (2 * h)
                an = float(np.atleast_1d(np.asarray(gu[k]))[j])
                # central difference: truncation O(h^2) plus round-off ~ eps |U| / h. Achieved: every difference
                # is within the round-off term alone (worst 0.39 of it, ~20 eps |U| / h, nonlinear with U ~ 3e9;
                # 0.14 closed), so its factor 50 stays (round-off varies with the CPU); with rel 1e-6 (was 1e-5,
                # 1e-4 for the ode element) the worst is 0.021 of tol (closed), 0.005 (table), 0.004 (ode)
                tol = rel * max(1.0, abs(fd)) + 50 * np.finfo(float).eps * abs(e0) / h
                assert abs(an - fd) <= tol, (k, j, an, fd, tol)


# free: its own compile (~40 s cold), `make examples` (CI); power, the default law, stays in `make test`
@pytest.mark.parametrize("alpha_law", [pytest.param("free", marks=pytest.mark.long), "power"])
def test_grad_closed_matches_finite_differences(synthetic, alpha_law):
    _grad_check(build_spec(synthetic, "closed", alpha_law=alpha_law), seed=1)


# both in `make examples` (CI): ode, a gradient through a batch of direct solves (~26 s on a cold JAX cache); table,
# through the strain drive's root per point (~35 s cold). make test keeps the root's own gradient
# (test_strain_root.py::test_root_gradient_matches_finite_differences) and the closed form's (above)
@pytest.mark.long
@pytest.mark.parametrize("element", ["table", "ode"])
def test_grad_nonlinear_matches_finite_differences(element):
    small = generate_synthetic(TRUTH_PARAMS, pressures_Pa=[0.141e6, 0.566e6], alpha_of_p=truth_alpha,
                               f_soft=[1e-6, 1e-5, 5e-5], f_comp=[1e-6, 1e-5], comp_pressures_Pa=[0.141e6], seed=5)
    spec = build_spec(small, "nonlinear", alpha_law="free", element=element)
    _grad_check(spec, seed=2, n_draws=1)


@pytest.fixture(scope="module")
def recovery(synthetic, tmp_path_factory):
    """The closed form on closed-form data with the shipped default sampler settings (CalibrationConfig():
    NUTS 4 x (1000 + 1000), target_accept_prob 0.9, dense Laplace metric, 16 MAP restarts)."""
    from stzjax.calibration import run_calibration

    path = tmp_path_factory.mktemp("synthetic") / "data"
    write_dataset(path, synthetic)
    truth = recovery_truth(synthetic.pressures, build_spec(synthetic, "closed").data.p_ref)
    out = tmp_path_factory.mktemp("calib")
    res = run_calibration(path, model="closed", out_dir=out, seed=0, n_curve_draws=100, truth=truth, verbose=False)
    print(res.timings, res.diagnostics.text())
    return res, truth


@pytest.mark.long  # the recovery calibration at the default settings (~170 s cold): `make examples` (CI)
def test_recovery_covers_every_parameter(recovery):
    # room, measured over sampler seeds 0-19 on these data (benchmarks/recovery_margin.py -> results/
    # recovery_margin.json): every truth inside its 99 % HDI at every seed, R-hat <= 1.0062, no divergence; the truths
    # nearest an edge sit at posterior quantiles 0.029-0.040 (log10_alpha[1]) and 0.950-0.961 (chi1_P), against edges
    # near 0.005 and 0.995: the seed-to-seed spread of those quantiles (+-0.006) is a quarter of the distance
    res, truth = recovery
    verdicts = assert_recovers_every_parameter(res, truth)
    # the power law ties the alphas together: every one is identified here, so every one was checked two-sided
    assert all(v == "identified" for v in verdicts.values()), verdicts


@pytest.mark.long  # compiles its own calibration or solves (20-100 s on a cold JAX cache): `make examples` (CI)
def test_free_alpha_recovery_two_sided_and_bounded_below(synthetic, tmp_path_factory):
    """One alpha per pressure (no law between them), default sampler settings: where alpha >> w the report says
    "bounded below only" and the truth is above its bound; elsewhere the truth is inside the HDI."""
    from stzjax.calibration import run_calibration

    path = tmp_path_factory.mktemp("synthetic_free") / "data"
    write_dataset(path, synthetic)
    res = run_calibration(path, model="closed", alpha_law="free", seed=0, n_curve_draws=20, figures=False,
                          verbose=False)
    truth = recovery_truth(synthetic.pressures, res.spec.data.p_ref)
    verdicts = assert_recovers_every_parameter(res, truth)
    kinds = [v.startswith("bounded below only") for v in verdicts.values()]
    assert any(kinds) and sum(not k for k in kinds) >= 3, verdicts  # both branches of the check ran
    # Not asserted: the sampler's diagnostics. Where alpha >> w the free law's lag z = w / alpha sits near 0 and the
    # posterior has a funnel there; with seed 0 the default settings give ~130 divergences and R-hat 1.014, which the
    # report flags (its diagnostics warning), and the intervals above still hold.


@pytest.mark.long  # the recovery calibration at the default settings (~170 s cold): `make examples` (CI)
def test_recovery_diagnostics(recovery):
    res, _ = recovery
    assert res.diagnostics.n_divergent == 0
    assert res.diagnostics.max_rhat <= 1.01
    assert res.diagnostics.n_solver_failures == 0
    # the default route: the MAP at a Newton-converged mode, no chain frozen, retried or repaired
    assert res.map.best_at_mode and res.map.n_converged >= 2, res.map.table()
    assert not any(h["frozen"] for h in res.nuts.health) and res.nuts.n_retries == 0 and not res.nuts.notes
    # no false alarm: the closed form's own curves (with their noise) pass its verdict
    assert res.fit.ok, res.fit.verdict()


@pytest.mark.long  # the recovery calibration at the default settings (~170 s cold): `make examples` (CI)
def test_report_files(recovery):
    import arviz as az

    res, _ = recovery
    for k in ("netcdf", "report", "softening", "compaction", "alpha_of_p", "pairs"):
        assert res.files[k].exists(), k
    idata = az.from_netcdf(res.files["netcdf"])
    for g in ("posterior", "sample_stats", "observed_data", "posterior_predictive", "log_likelihood"):
        assert g in idata.groups(), g
    assert "n_solver_failures" in idata.sample_stats
    text = res.files["report"].read_text()
    assert "Identifiability" in text and "R-hat" in text
    assert np.isfinite(res.map.log_density)


@pytest.fixture(scope="module")
def auto_spec():
    # auto_reference fits the closed-form MAP (8 restarts); build_spec masks the points whose closed-form error
    # bound exceeds noise sd / 3 there (and runs no optimizer itself)
    from stzjax.calibration import auto_reference

    ds = load_dataset(reconstructed_path())
    ref = auto_reference(ds, "auto", alpha_law="power")
    return build_spec(ds, "auto", alpha_law="power", reference=ref), ref


def test_auto_mask_nontrivial_and_forward_matches_parts(auto_spec):
    """On the shipped data the auto mask selects some (not most) points, and the auto forward at the MAP equals
    the closed form on the closed points and the nonlinear element on the others (one evaluation, no sampling)."""
    from stzjax.calibration.spec import predict_points
    from stzjax.forward import make_forward

    spec, ref = auto_spec
    d = spec.data
    mask = np.asarray(spec.forward.use_nonlinear, bool)
    n = d.n_soft + d.n_comp
    assert mask.shape == (n,)
    assert 0 < mask.sum() < 0.5 * n, (int(mask.sum()), n)
    assert np.shape(ref["log10_alpha"]) == (d.n_pressures,)
    soft, comp, _, ok = (np.asarray(x) for x in predict_points(spec, ref, d.cond_idx, d.f))
    s_cf, c_cf, _, _ = (np.asarray(x) for x in predict_points(spec, ref, d.cond_idx, d.f,
                                                              forward=make_forward("closed")))
    idx = np.nonzero(mask)[0]
    s_nl, c_nl, _, ok_nl = (np.asarray(x) for x in predict_points(spec, ref, d.cond_idx[idx], d.f[idx],
                                                                  forward=make_forward("nonlinear")))
    assert ok.all() and ok_nl.all()
    closed = ~mask
    np.testing.assert_array_equal(soft[closed], s_cf[closed])
    np.testing.assert_array_equal(comp[closed], c_cf[closed])
    # achieved 0 (measured with the library's PointPredictions fields; the same table evaluation, grouped or not);
    # rtol 1e-13 (floor; was 1e-9), atol 1e-18 (was 1e-14, which alone was 2e-8 of the smallest compaction, 4.7e-7)
    np.testing.assert_allclose(soft[idx], s_nl, rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(comp[idx], c_nl, rtol=1e-13, atol=1e-18)
    # The masked points really use the element (which differs from the closed form there).
    fam = np.where(idx < d.n_soft, s_nl, c_nl)
    fam_cf = np.where(idx < d.n_soft, s_cf[idx], c_cf[idx])
    assert np.max(np.abs(fam - fam_cf)) > 0


# ---- Does the model fit? (calibration.checks, calibration.compare) ------------------------------------------
#: Short chains: the fit checks and LOO need a posterior, not a converged tail (the recovery tests check that);
#: 500 Adam steps for the MAP that starts NUTS (its warmup adapts from there; the default 2000 is the recovery's).
SHORT = dict(num_warmup=200, num_samples=200, num_chains=2, seed=0, alpha_law="power", n_restarts=8, map_steps=500,
             n_curve_draws=20, figures=False, verbose=False)


@pytest.fixture(scope="module")
def nonlinear_on_closed_data(recovery):
    from stzjax.calibration import run_calibration

    res, _ = recovery
    return run_calibration(res.spec.data.dataset, model="nonlinear", **SHORT)


@pytest.mark.long  # a second (nonlinear) calibration for the comparison: `make examples` (CI), not `make test`
def test_closed_data_closed_verdict_passes_and_is_preferred(recovery, nonlinear_on_closed_data):
    from stzjax.calibration.compare import ComparisonResult, compare_table

    res_cf, _ = recovery
    assert res_cf.fit.ok, res_cf.fit.verdict()
    results = {"closed": res_cf, "nonlinear": nonlinear_on_closed_data}
    res = ComparisonResult(compare_table(results), results)
    assert res.preferred == "closed", res.table
    # statistical (LOO on short seeded chains; a CPU's floating-point order moves the draws): achieved 3.1 dse
    assert res.margin_dse > 2.0, res.table


@pytest.mark.long  # two calibrations (~30 s): `make examples` (CI), not `make test`
def test_small_drives_neither_model_preferred():
    """At small drives (x_hat < 0.3 everywhere) the closed form and the element agree far inside the noise:
    LOO must not prefer either beyond 2 dse."""
    from stzjax import closed_form as cf
    from stzjax.calibration import run_calibration
    from stzjax.calibration.compare import ComparisonResult, compare_table

    pressures = [0.283e6, 0.566e6, 1.131e6]
    ds = generate_synthetic(TRUTH_PARAMS, pressures_Pa=pressures, alpha_of_p=truth_alpha,
                            f_soft=np.geomspace(1e-6, 4e-6, 8), f_comp=np.geomspace(1e-6, 4e-6, 6),
                            comp_pressures_Pa=[0.566e6], seed=5)
    cond = ds.make_conditions(jnp.asarray(truth_alpha(ds.pressures)))
    assert float(np.max(cf.x_hat(TRUTH_PARAMS, cond, 4e-6))) < 0.3
    # the weakly informative small-drive posterior makes long NUTS trajectories: shorter chains still give LOO
    results = {m: run_calibration(ds, model=m, **dict(SHORT, num_warmup=150, num_samples=150))
               for m in ("closed", "nonlinear")}
    res = ComparisonResult(compare_table(results), results)
    # statistical (LOO on short seeded chains): the lead in dse is noise when the models agree (0.82 dse here, 1.87
    # and 2.16 on other machines), its size in nats is not: achieved 0.19 +- 0.23 nats, a tenth of the 2 nats asserted
    # (half of compare.SMALL_ELPD_DIFF, under which the verdict does not prefer either model whatever the dse)
    lead = float(res.table.loc[res.runner_up, "elpd_diff"])
    assert abs(lead) < 2.0, res.table
    assert "do not distinguish" in res.verdict()
    assert all(r.fit.ok for r in results.values())


@pytest.mark.long  # its own calibration (~45 s cold); make test checks the verdict on the recovery's data
def test_shipped_data_closed_verdict_passes():
    """No false alarm on the shipped data: the closed form's own curves (with their noise) pass its verdict."""
    from stzjax.calibration import run_calibration

    res = run_calibration(load_dataset(reconstructed_path()), model="closed", **SHORT)
    assert res.fit.ok, res.fit.verdict()
    assert res.fit.overall["p_value"] > 0.01  # statistical: achieved p = 0.29


def test_packing_bound_narrows_the_prior_by_its_stated_rule():
    """The prior's physical criterion (calibration.model.packing_bound): its log weight is the stated formula of the
    compaction predicted at every point of the design, prior_draws keep draws with probability exp(weight), and the
    narrowed prior still spans the ranges the issue requires (chi0 0.03-0.12, log10 p0 +- 3, log10 epsM +- 1.5)."""
    from stzjax.calibration import Priors, build_spec
    from stzjax.calibration.model import PACKING_WALL_WIDTH
    from stzjax.calibration.posterior import prior_draws
    from numpyro.infer import Predictive

    from stzjax.calibration.spec import packing_log_weights, predict_points

    spec = build_spec(load_dataset(reconstructed_path()), "closed")
    d = spec.data
    box = Predictive(spec.model, num_samples=64, return_sites=latent_sites(spec) + ["log10_alpha"])(
        jax.random.PRNGKey(1), y_soft=None, y_comp=None)
    box = {k: np.asarray(v) for k, v in box.items()}
    w = packing_log_weights(spec, {k: box[k] for k in latent_sites(spec)})
    b = Priors().packing_bound
    for i in range(8):
        comp = np.asarray(predict_points(spec, {k: v[i] for k, v in box.items()}, d.cond_idx, d.f).compaction)
        want = -0.5 * np.sum((np.log(np.maximum(np.abs(comp), b) / b) / PACKING_WALL_WIDTH) ** 2)
        assert w[i] == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert np.any(w < -10) and np.any(w == 0)  # the box priors put draws on both sides of the bound
    draws = prior_draws(spec, num_samples=2000, seed=0)
    assert len(draws["chi0"]) == 2000
    # kept draws: every weight within what rejection leaves (a weight of -20 is kept with probability 2e-9)
    assert np.min(packing_log_weights(spec, {k: draws[k] for k in latent_sites(spec)})) > -20
    q = lambda k, p: float(np.quantile(draws[k], p))  # noqa: E731
    # measured on the shipped design, 2000 draws, over prior seeds 0-19 (benchmarks/results/statistical_margins.json,
    # "packing"): chi0 q0 0.0300-0.0304, q99.5 0.135-0.154 (mean 0.141, sd 0.005: the closest bound, 3.9 sd away);
    # log10 p0 q01 23.0-24.2, q99 37.4-38.3; log10 epsM q01 2.7-3.1, q99 9.3-9.8 (>= 9 sd from their bounds)
    assert q("chi0", 0.0) < 0.035 and q("chi0", 0.995) > 0.12
    assert q("log10_p0", 0.01) < 28.0 and q("log10_p0", 0.99) > 34.0
    assert q("log10_epsM", 0.01) < 5.5 and q("log10_epsM", 0.99) > 8.5
    off = build_spec(load_dataset(reconstructed_path()), "closed", priors=Priors(packing_bound=np.inf))
    assert np.all(packing_log_weights(off, {k: box[k] for k in latent_sites(off)}) == 0.0)


@pytest.mark.long  # a NUTS run of the lag coordinate: make examples (CI runs both)
def test_power_law_samples_the_lag_smooth_through_alpha_to_infinity():
    """The power law samples z_ref = w_ref / alpha_ref (calibration.model): log10_alpha_ref = log10(w_ref / |z_ref|) is
    deterministic, and the log density is smooth through z_ref = 0 (alpha_ref -> infinity, where the data bound
    alpha from below only): even in z_ref, finite, and with a slope that shrinks to 0 there, instead of the wall
    of the log10 alpha_ref parameterization."""
    import jax
    import jax.numpy as jnp
    import numpyro
    from numpyro.infer.util import log_density

    from stzjax.calibration.fit import paper_start
    from stzjax.calibration.spec import latent_sites

    spec = build_spec(load_dataset(reconstructed_path()), "closed")
    sites = latent_sites(spec)
    assert {"alpha_lag_ref", "alpha_n", "alpha_scatter_z"} <= set(sites) and "log10_alpha_ref" not in sites
    base = {k: jnp.asarray(v) for k, v in paper_start(spec).items() if k in sites}

    def logp(z):
        vals = {**base, "alpha_lag_ref": z}
        return log_density(numpyro.handlers.substitute(spec.model, data=vals), (), spec.observed, {})[0]

    tr = numpyro.handlers.trace(numpyro.handlers.substitute(spec.model, data={**base, "alpha_lag_ref": 0.3})).get_trace(
        **spec.observed)
    np.testing.assert_allclose(float(tr["log10_alpha_ref"]["value"]), np.log10(spec.data.omega_law_ref / 0.3), rtol=1e-12)
    zs = jnp.array([1e-5, 1e-4, 1e-3, 1e-2])
    lp, grad = jax.vmap(jax.value_and_grad(logp))(zs)
    lm = jax.vmap(logp)(-zs)
    assert np.all(np.isfinite(np.asarray(lp))) and np.all(np.isfinite(np.asarray(grad)))
    np.testing.assert_allclose(np.asarray(lm), np.asarray(lp), rtol=1e-12)  # even in z (the sign is not identified)
    g = np.abs(np.asarray(grad))
    # the slope vanishes linearly towards z = 0 (the likelihood is quadratic in the lag there): achieved d log p / dz
    # = 1.477e5 z to 0.3 % over z = 1e-5 .. 1e-2; the old coordinate's slope grew without bound as alpha rose
    slope = g / np.asarray(zs)
    np.testing.assert_allclose(slope, slope[0], rtol=0.02)
