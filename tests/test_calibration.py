"""Calibration: bad input, gradients of the log density, MAP + NUTS parameter recovery, report files."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stzjax  # noqa: F401  (float64)
from stzjax.calibration import build_spec
from stzjax.calibration.spec import latent_sites
from stzjax.choices import MODELS
from stzjax.data import DataError, generate_synthetic, load_dataset, reconstructed_path, write_dataset
from stzjax.params import STZParams

TRUTH_PARAMS = STZParams(chi0=0.07, chi1_S=0.025, chi1_P=0.011, log10_p0=30.8, epsM=3.0e7)


def truth_alpha(p):
    return 6.0e4 * (np.asarray(p) / 0.3e6) ** (-0.7)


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


def test_single_pressure(synthetic):
    ds1 = generate_synthetic(TRUTH_PARAMS, pressures_Pa=[0.141e6], alpha_of_p=truth_alpha,
                             comp_pressures_Pa=[0.141e6], seed=3)
    with pytest.raises(ValueError, match="alpha_law='power' needs softening at >= 2 pressures"):
        build_spec(ds1, alpha_law="power")
    from stzjax.calibration import fit_map

    m = fit_map(build_spec(ds1, alpha_law="free"), n_restarts=4, num_steps=1500)
    assert np.isfinite(m.log_density) and np.shape(m.values["log10_alpha"]) == (1,)


def _grad_check(spec, seed, n_draws=2, rel=1e-5):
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
                # central difference: truncation O(h^2) plus round-off ~ eps |U| / h
                tol = rel * max(1.0, abs(fd)) + 50 * np.finfo(float).eps * abs(e0) / h
                assert abs(an - fd) <= tol, (k, j, an, fd, tol)


@pytest.mark.parametrize("alpha_law", ["free", "power"])
def test_grad_closed_matches_finite_differences(synthetic, alpha_law):
    _grad_check(build_spec(synthetic, "closed", alpha_law=alpha_law), seed=1)


@pytest.mark.slow
@pytest.mark.parametrize("element", ["table", "ode"])
def test_grad_nonlinear_matches_finite_differences(element):
    small = generate_synthetic(TRUTH_PARAMS, pressures_Pa=[0.141e6, 0.566e6], alpha_of_p=truth_alpha,
                               f_soft=[1e-6, 1e-5, 5e-5], f_comp=[1e-6, 1e-5], comp_pressures_Pa=[0.141e6], seed=5)
    spec = build_spec(small, "nonlinear", alpha_law="free", element=element)
    _grad_check(spec, seed=2, n_draws=1, rel=1e-4 if element == "ode" else 1e-5)


@pytest.fixture(scope="module")
def recovery(synthetic, tmp_path_factory):
    from stzjax.calibration import run_calibration

    path = tmp_path_factory.mktemp("synthetic") / "data"
    write_dataset(path, synthetic)
    truth = {"chi0": 0.07, "chi1_S": 0.025, "chi1_P": 0.011, "log10_p0": 30.8, "log10_epsM": float(np.log10(3e7)),
             "log10_alpha": np.log10(truth_alpha(synthetic.pressures))}
    out = tmp_path_factory.mktemp("calib")
    res = run_calibration(path, model="closed", out_dir=out, num_warmup=500, num_samples=500, num_chains=4, seed=0,
                          alpha_law="power", target_accept_prob=0.95, n_curve_draws=100, truth=truth, verbose=False)
    print(res.timings, res.diagnostics.text())
    return res, truth


def test_recovery_hdi_covers_truth(recovery):
    from stzjax.calibration.diagnostics import hdi

    res, truth = recovery
    d = res.spec.data
    for k in ("chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM"):
        lo, hi = hdi(res.nuts.samples[k].reshape(-1))[0]
        assert lo <= truth[k] <= hi, (k, lo, hi, truth[k])
    la = res.nuts.samples["log10_alpha"]
    h = hdi(la.reshape(-1, d.n_pressures))
    w = np.array([d.cond_omega[(d.cond_pidx == i) & (d.cond_wave == "S")][0] for i in range(d.n_pressures)])
    checked = 0
    for i in range(d.n_pressures):
        if 10 ** truth["log10_alpha"][i] / w[i] < 3:
            assert h[i, 0] <= truth["log10_alpha"][i] <= h[i, 1], (i, h[i], truth["log10_alpha"][i])
            checked += 1
    assert checked >= 3


def test_recovery_diagnostics(recovery):
    res, _ = recovery
    assert res.diagnostics.n_divergent == 0
    assert res.diagnostics.max_rhat <= 1.01
    assert res.diagnostics.n_solver_failures == 0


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
    # build_spec(model="auto") fits the closed-form MAP (8 restarts) and masks the points whose closed-form error
    # bound exceeds noise sd / 3 there; the MAP values are kept as spec.auto_reference.
    return build_spec(load_dataset(reconstructed_path()), "auto", alpha_law="power")


def test_auto_mask_nontrivial_and_forward_matches_parts(auto_spec):
    """On the shipped data the auto mask selects some (not most) points, and the auto forward at the MAP equals
    the closed form on the closed points and the nonlinear element on the others (one evaluation, no sampling)."""
    from stzjax.calibration.spec import predict_points
    from stzjax.forward import make_forward

    spec = auto_spec
    d = spec.data
    mask = np.asarray(spec.forward.use_nonlinear, bool)
    n = d.n_soft + d.n_comp
    assert mask.shape == (n,)
    assert 0 < mask.sum() < 0.5 * n, (int(mask.sum()), n)
    ref = spec.auto_reference
    assert ref is not None and np.shape(ref["log10_alpha"]) == (d.n_pressures,)
    soft, comp, ok = (np.asarray(x) for x in predict_points(spec, ref, d.cond_idx, d.f))
    s_cf, c_cf, _ = (np.asarray(x) for x in predict_points(spec, ref, d.cond_idx, d.f, forward=make_forward("closed")))
    idx = np.nonzero(mask)[0]
    s_nl, c_nl, ok_nl = (np.asarray(x) for x in predict_points(spec, ref, d.cond_idx[idx], d.f[idx],
                                                               forward=make_forward("nonlinear")))
    assert ok.all() and ok_nl.all()
    closed = ~mask
    np.testing.assert_array_equal(soft[closed], s_cf[closed])
    np.testing.assert_array_equal(comp[closed], c_cf[closed])
    np.testing.assert_allclose(soft[idx], s_nl, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(comp[idx], c_nl, rtol=1e-9, atol=1e-14)
    # The masked points really use the element (which differs from the closed form there).
    fam = np.where(idx < d.n_soft, s_nl, c_nl)
    fam_cf = np.where(idx < d.n_soft, s_cf[idx], c_cf[idx])
    assert np.max(np.abs(fam - fam_cf)) > 0


def _element_softening(params, cond, f):
    from stzjax.forward import element_observables

    return element_observables(params, cond, f).softening


def _element_compaction(params, cond, f):
    from stzjax.forward import element_observables

    return element_observables(params, cond, f).compaction


@pytest.fixture(scope="module")
def nonlinear_recovery(tmp_path_factory):
    """Data generated by DIRECT diffrax solves of the nonlinear element (not the table), calibrated with the
    nonlinear model through the table: NUTS 4 x (500 + 500)."""
    from stzjax.calibration import run_calibration

    ds = generate_synthetic(TRUTH_PARAMS, alpha_of_p=truth_alpha, seed=12, softening_fn=_element_softening,
                            compaction_fn=_element_compaction)
    path = tmp_path_factory.mktemp("synthetic_nl") / "data"
    write_dataset(path, ds)
    truth = {"chi0": 0.07, "chi1_S": 0.025, "chi1_P": 0.011, "log10_p0": 30.8, "log10_epsM": float(np.log10(3e7)),
             "log10_alpha": np.log10(truth_alpha(ds.pressures))}
    res = run_calibration(path, model="nonlinear", out_dir=tmp_path_factory.mktemp("calib_nl"), num_warmup=500,
                          num_samples=500, num_chains=4, seed=0, alpha_law="power", n_restarts=4, n_curve_draws=50,
                          figures=False, verbose=False)
    return res, truth, path


def test_nonlinear_recovery_hdi_covers_truth(nonlinear_recovery):
    from stzjax.calibration.diagnostics import hdi

    res, truth, _ = nonlinear_recovery
    for k in ("chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM"):
        lo, hi = hdi(res.nuts.samples[k].reshape(-1))[0]
        assert lo <= truth[k] <= hi, (k, lo, hi, truth[k])
    d = res.spec.data
    h = hdi(res.nuts.samples["log10_alpha"].reshape(-1, d.n_pressures))
    w = np.array([d.cond_omega[(d.cond_pidx == i) & (d.cond_wave == "S")][0] for i in range(d.n_pressures)])
    low = 10 ** truth["log10_alpha"] / w < 3
    assert low.sum() >= 3
    for i in np.nonzero(low)[0]:
        assert h[i, 0] <= truth["log10_alpha"][i] <= h[i, 1], (i, h[i], truth["log10_alpha"][i])
    assert res.diagnostics.n_divergent == 0 and res.diagnostics.max_rhat <= 1.01
    assert res.diagnostics.n_solver_failures == 0
    # The table agrees with direct solves at the posterior median far inside the noise.
    assert res.element_check["n_direct_failed"] == 0
    assert res.element_check["max_softening_in_sd"] < 0.01
    assert res.element_check["max_compaction_in_sd"] < 0.01


def test_closed_form_fits_element_data_worse(nonlinear_recovery):
    """On data from the nonlinear element the closed form's MAP log density is far below the nonlinear one's
    (same priors): the least-model rule has a measurable reason to pick the element at large drives."""
    from stzjax.calibration import fit_map

    res, _, path = nonlinear_recovery
    closed = fit_map(build_spec(path, "closed", alpha_law="power"), n_restarts=8)
    assert res.map.log_density - closed.log_density > 50.0, (res.map.log_density, closed.log_density)


# ---- Does the model fit? (calibration.checks, calibration.compare) ------------------------------------------
#: Short chains: the fit checks and LOO need a posterior, not a converged tail (the recovery tests check that).
SHORT = dict(num_warmup=200, num_samples=200, num_chains=2, seed=0, alpha_law="power", n_restarts=8,
             n_curve_draws=20, figures=False, verbose=False)


@pytest.fixture(scope="module")
def closed_on_element_data(nonlinear_recovery):
    from stzjax.calibration import run_calibration

    _, _, path = nonlinear_recovery
    return run_calibration(path, model="closed", **SHORT)


def test_fit_verdict_on_element_data(nonlinear_recovery, closed_on_element_data, capsys):
    """Data made by direct element solves (drives up to 1e-4, pressures down to 0.071 MPa): the closed form's
    verdict fails and names the failing curves and the points outside its validity; the nonlinear model's passes."""
    res_nl = nonlinear_recovery[0]
    assert res_nl.fit.ok, res_nl.fit.verdict()
    fit = closed_on_element_data.fit
    assert not fit.ok
    failing = [c for c in fit.curves if c["fails"]]
    assert len(failing) >= 3, fit.failures
    # the misfit sits at low pressure, where the drive is strongest relative to the closed form's validity
    assert min(c["p_MPa"] for c in failing) < 0.2
    assert fit.validity["n_flagged"] > 0 and all(q["share"] >= 0.5 for q in fit.validity["flagged"])
    assert "does not describe the data" in fit.verdict()
    # The CLI's warning says model misfit, not sampler trouble, and --strict exits 5 on it.
    from stzjax.cli import _warn

    assert _warn(closed_on_element_data, strict=True) == 5
    err = capsys.readouterr().err
    assert "DOES NOT FIT THE DATA (not a sampler problem" in err
    text_section = "\n".join(__import__("stzjax.calibration.report", fromlist=["x"]).fit_section(
        closed_on_element_data))
    assert "THE MODEL DOES NOT FIT THE DATA" in text_section and "Failing curves" in text_section


def test_compare_prefers_nonlinear_on_element_data(nonlinear_recovery, closed_on_element_data, tmp_path):
    from stzjax.calibration.compare import ComparisonResult, compare_table, write_comparison

    results = {"closed": closed_on_element_data, "nonlinear": nonlinear_recovery[0]}
    res = ComparisonResult(compare_table(results), results)
    assert res.preferred == "nonlinear" and res.margin_dse > 4.0, res.table
    assert "the data prefer nonlinear over closed" in res.verdict()
    files = write_comparison(res, tmp_path)
    for k in ("csv", "json", "markdown", "png"):
        assert files[k].exists(), k
    assert "prefer nonlinear" in files["markdown"].read_text()


@pytest.fixture(scope="module")
def nonlinear_on_closed_data(recovery):
    from stzjax.calibration import run_calibration

    res, _ = recovery
    return run_calibration(res.spec.data.dataset, model="nonlinear", **SHORT)


def test_closed_data_closed_verdict_passes_and_is_preferred(recovery, nonlinear_on_closed_data):
    from stzjax.calibration.compare import ComparisonResult, compare_table

    res_cf, _ = recovery
    assert res_cf.fit.ok, res_cf.fit.verdict()
    results = {"closed": res_cf, "nonlinear": nonlinear_on_closed_data}
    res = ComparisonResult(compare_table(results), results)
    assert res.preferred == "closed", res.table
    assert res.margin_dse > 2.0, res.table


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
    assert abs(res.margin_dse) <= 2.0, res.table
    assert "do not distinguish" in res.verdict()
    assert all(r.fit.ok for r in results.values())
