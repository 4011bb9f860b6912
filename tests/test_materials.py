"""The materials study's joint calibration statistic (benchmarks/materials.py `joint`) on posteriors whose answer is
known: correlated Gaussian "posteriors" with the truth drawn from them (calibrated) or displaced (not)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

import materials


def _posterior(rng, mean, cov, n_draws=4000):
    x = rng.multivariate_normal(mean, cov, size=n_draws)
    samples = {"a": x[:, 0].reshape(4, -1), "b": x[:, 1:].reshape(4, -1, x.shape[1] - 1)}
    return SimpleNamespace(nuts=SimpleNamespace(samples=samples))


def test_joint_share_is_uniform_when_the_truth_is_a_draw_and_small_when_it_is_not():
    rng = np.random.default_rng(0)
    d = 6
    a = rng.standard_normal((d, d))
    cov = a @ a.T + 0.05 * np.eye(d)  # strongly correlated, as the STZ posteriors are
    mean = rng.standard_normal(d)
    shares = []
    for _ in range(200):
        res = _posterior(rng, mean, cov, 2000)
        t = rng.multivariate_normal(mean, cov)
        j = materials.joint(res, {"a": float(t[0]), "b": list(t[1:])})
        assert j["dof"] == d
        shares.append(j["share_of_draws_farther"])
    # uniform on (0, 1): 200 shares, Kolmogorov-Smirnov distance below its 1 % critical value (0.115); measured over
    # 15 seeds 0.045 .. 0.075
    s = np.sort(shares)
    ks = np.max(np.maximum(np.arange(1, 201) / 200 - s, s - np.arange(200) / 200))
    assert ks < 0.115, ks
    # a truth displaced by 5 sd along the posterior's tightest direction is far out jointly (d2 = 25: a chi2_6 tail
    # of 3.4e-4), though no parameter's own z shows it
    ev, evec = np.linalg.eigh(cov)
    t = mean + 5 * np.sqrt(ev[0]) * evec[:, 0]
    res = _posterior(rng, mean, cov)
    j = materials.joint(res, {"a": float(t[0]), "b": list(t[1:])})
    # measured over 15 seeds: share <= 7.5e-4, d2 24.1 .. 26.5 (the draws' mean and covariance are estimates)
    assert j["share_of_draws_farther"] < 0.005 and abs(j["mahalanobis2"] - 25.0) < 4.0, j
    assert np.all(np.abs(t - mean) / np.sqrt(np.diag(cov)) < 2.0)  # no single parameter shows it (measured <= 1.19)


def test_packing_rule_keeps_the_materials_of_the_prior_and_rejects_those_behind_its_wall():
    """materials.in_prior is the production prior's packing rejection (calibration.model.packing_bound's weight as
    an acceptance probability, as the SBC draws its truths): a weight of 0 always passes, one of -60 never does, and
    the draw is a seeded function of the material. On the committed datasets: material 1's truth predicts |dV/V|
    within the bound everywhere (weight 0), material 4's does not (13 points beyond; weight -65.8)."""
    from pathlib import Path

    import materials as mt
    from stzjax.data import load_dataset

    assert all(mt.in_prior({"index": i}, 0.0, 2312) for i in range(50))
    assert not any(mt.in_prior({"index": i}, -60.0, 2312) for i in range(50))
    half = [mt.in_prior({"index": i}, np.log(0.5), 2312) for i in range(400)]
    assert 0.4 < np.mean(half) < 0.6  # binomial(400, 0.5): sd 0.025, so +- 4 sd
    assert half == [mt.in_prior({"index": i}, np.log(0.5), 2312) for i in range(400)]
    results = Path(mt.__file__).parent / "results"
    # the committed study's material dicts (drawing them again costs a table evaluation per draw tried)
    mats = {m["index"]: m for m in json.loads((results / "materials.json").read_text())["materials"]}
    w1 = mt.packing_log_weight(mats[1], load_dataset(results / "materials_data" / "material_1"))
    w4 = mt.packing_log_weight(mats[4], load_dataset(results / "materials_data" / "material_4"))
    assert w1 == 0.0 and w4 < -60.0, (w1, w4)


def _run(material, fit_passes, validity_flagged=None):
    r = {"material": material, "model": "closed", "wall_s": 1.0, "max_rhat": 1.001, "min_ess_bulk": 900.0,
         "min_ess_tail": 800.0, "n_retries": 0, "n_extensions": 0, "chains_dropped": [], "fit_passes": fit_passes,
         "parameters": [{"inside": True, "z": 0.5}]}
    if validity_flagged is not None:
        r["validity_flagged"] = validity_flagged
    return r


def test_a_closed_run_warns_when_its_verdict_fails_or_its_validity_check_flags_points():
    # passes and flags nothing: not warned; fails: warned; passes but flags 3 points (the report advises
    # --model auto): warned
    s = materials._summarize([_run(1, True, 0), _run(2, False, 0), _run(3, True, 3)])["closed"]
    assert s["fit_passes"] == 2 and s["materials_warned"] == 2
    # a run that predates the validity record: the count is unknown, not a guess
    assert materials._summarize([_run(1, True, 0), _run(2, True)])["closed"]["materials_warned"] is None


def test_rerun_names_material_indices():
    import pytest

    with pytest.raises(SystemExit) as e:
        materials.main(["--rerun", "1,three"])
    assert e.value.code == 2  # argparse's usage error, before anything runs
