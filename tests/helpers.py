"""What several test files (and benchmarks/recovery_margin.py) share: the synthetic truth their calibrations recover
(not the paper's values, so that no recovery test starts at the values that made the shipped data) and the check that
a calibration recovers it."""

from __future__ import annotations

import numpy as np

from stzjax.params import STZParams

#: the parameters the synthetic recovery datasets are made with
TRUTH_PARAMS = STZParams(chi0=0.07, chi1_S=0.025, chi1_P=0.011, log10_p0=30.8, epsM=3.0e7)


#: the truth's alpha(p) falls as p^-ALPHA_N (the power law's alpha_n)
ALPHA_N = 0.7


def truth_alpha(p):
    """The truth's alpha(p) (1/s) at pressures p (Pa): a power law with exponent -ALPHA_N."""
    return 6.0e4 * (np.asarray(p) / 0.3e6) ** (-ALPHA_N)


def recovery_truth(pressures, p_ref) -> dict:
    """The generating values in the sampled parameterization, the power law's hyperparameters included."""
    t = TRUTH_PARAMS
    return {"chi0": t.chi0, "chi1_S": t.chi1_S, "chi1_P": t.chi1_P, "log10_p0": t.log10_p0,
            "log10_epsM": float(np.log10(t.epsM)), "log10_alpha": np.log10(truth_alpha(pressures)),
            "log10_alpha_ref": float(np.log10(truth_alpha(p_ref))), "alpha_n": ALPHA_N}


#: Every parameter is checked at once (5 globals, 2 hyperparameters, 6 alphas): at the 99 % HDI a calibrated
#: posterior misses one of 13 with probability ~12 % (independent checks), at 94 % ~55 %. SBC
#: (benchmarks/sbc.py) is what checks the intervals' coverage; this checks one dataset end to end.
RECOVERY_HDI = 0.99


def assert_recovers_every_parameter(res, truth, prob=RECOVERY_HDI) -> dict:
    """Each global and hyperparameter inside its `prob` HDI; each alpha(p) as the report states it: inside its HDI
    where the report calls it identified (or weakly), above the report's 97 % lower bound where it says "bounded
    below only". Returns {alpha label: the report's verdict}."""
    from stzjax.calibration.diagnostics import hdi

    names = ["chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM"]
    names += ["log10_alpha_ref", "alpha_n"] if res.spec.alpha_law == "power" else []
    for k in names:
        lo, hi = hdi(res.nuts.samples[k].reshape(-1), prob)[0]
        assert lo <= truth[k] <= hi, (k, lo, hi, truth[k])
    rows = {r["parameter"]: r for r in res.identifiability}
    n_p = res.spec.data.n_pressures
    h = hdi(res.nuts.samples["log10_alpha"].reshape(-1, n_p), prob)
    verdicts = {}
    for i in range(n_p):
        row, t = rows[f"log10_alpha[{i}]"], truth["log10_alpha"][i]
        verdicts[row["parameter"]] = row["verdict"]
        if row["verdict"].startswith("bounded below only"):
            assert t >= row["q03"], (i, row, t)  # the report's claim: alpha >= 10**q03 (97 %)
        else:
            assert h[i, 0] <= t <= h[i, 1], (i, row["verdict"], h[i], t)
    return verdicts


def element_softening(params, cond, f):
    """Softening of a DIRECT nonlinear element solve (not the table): the generator of the nonlinear recovery data."""
    from stzjax.forward import element_observables

    return element_observables(params, cond, f).softening


def element_compaction(params, cond, f):
    """Compaction of a DIRECT nonlinear element solve (not the table)."""
    from stzjax.forward import element_observables

    return element_observables(params, cond, f).compaction


def nonlinear_recovery_dataset():
    """The nonlinear recovery test's data (tests/test_calibration_element.py): direct element solves at the truth,
    data seed 12."""
    from stzjax.synthetic import generate_synthetic

    return generate_synthetic(TRUTH_PARAMS, alpha_of_p=truth_alpha, seed=12, softening_fn=element_softening,
                              compaction_fn=element_compaction)


#: the nonlinear recovery test's sampler settings: the defaults with chains of 4 x (500 + 500), power law
NONLINEAR_RECOVERY_RUN = {"num_warmup": 500, "num_samples": 500, "num_chains": 4, "alpha_law": "power"}


def assert_grad_matches_central_differences(fn, theta, rtol, atol_times_h):
    """jax.grad(fn)(theta) against central differences at h = 1e-6 |theta_i| per component (fn jitted once):
    assert_allclose(grad_i, fd_i, rtol, atol = atol_times_h / h)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    g = np.asarray(jax.jit(jax.grad(fn))(theta))
    fn = jax.jit(fn)
    for i in range(len(theta)):
        h = 1e-6 * float(theta[i])
        e = jnp.zeros(len(theta)).at[i].set(h)
        fd = (float(fn(theta + e)) - float(fn(theta - e))) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=rtol, atol=atol_times_h / h)
