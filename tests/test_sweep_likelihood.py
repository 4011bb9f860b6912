"""The sweep likelihood (stzjax.calibration.sweep_likelihood, `--likelihood sweeps`; issue 26 item 1): its pieces
against independent computations (a quadrature over the gain, a dense grid for the peak, the numpy generator's curves),
and a calibration of the cheapest raw-sweep set from generate_dispersive_sweeps (item 3's cheapest set)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from stzjax.calibration import CalibrationConfig, build_spec, fit_map, run_calibration
from stzjax.calibration.checks import sweep_fit_checks
from stzjax.calibration.spec import ModelSpec
from stzjax.calibration.sweep_likelihood import gain_marginal_log_likelihood, resonance_shapes
from stzjax.extract import fit_sweeps, sweeps_to_dataset
from stzjax.forward import make_forward
from stzjax.params import Condition, STZParams
from stzjax.design import laplace_draws
from stzjax.synthetic import generate_dispersive_sweeps, reconstructed_alpha, reconstructed_v0

pytestmark = pytest.mark.xdist_group("test_sweep_likelihood")

#: the cheapest set: two pressures, S and P, five levels, 25 frequencies a sweep (200 points)
CHEAP = dict(pressures_Pa=(0.071e6, 0.283e6), levels=tuple(np.geomspace(1e-6, 1e-4, 5)), n_freq=25, noise_rel=0.01,
             seed=7)

#: the rising loss's test set: the cheapest set with a non-STZ loss Q0^-1 + c f_hat, its rise at the strongest drive
#: (c 1e-4 = 0.01) twice the baseline
RISING_SLOPE = 100.0


@pytest.fixture(scope="module")
def cheap():
    sw = generate_dispersive_sweeps(**CHEAP)
    ds, _ = sweeps_to_dataset(sw, fit_sweeps(sw))
    return sw, ds



def test_gain_marginal_equals_a_quadrature_over_the_gain():
    """log L_j (Laplace over g, flat in log g) against the log of the integral over ln g of the Gaussian likelihood
    of a = g h + noise, by scipy.quad; and unchanged by h -> c h. At 1 % noise the Laplace error is O(1e-5) nats."""
    rng = np.random.default_rng(3)
    n = 30
    x = np.linspace(-3, 3, n)
    h = 1.0 / np.sqrt((1 - (1 + 0.01 * x) ** 2) ** 2 + 1e-4)
    s = 0.01 * 2.5 * h
    a = 2.5 * h + s * rng.standard_normal(n)
    w = np.ones(n)
    ll = float(gain_marginal_log_likelihood(*(jnp.asarray(v)[None] for v in (h, a, s, w)))[0])

    def integrand(lng, shift):
        g = np.exp(lng)
        return np.exp(-0.5 * np.sum(((a - g * h) / s) ** 2) + shift)

    g_hat = np.sum(a * h / s**2) / np.sum(h**2 / s**2)
    shift = 0.5 * np.sum(((a - g_hat * h) / s) ** 2)
    val, _ = quad(integrand, np.log(g_hat) - 0.05, np.log(g_hat) + 0.05, args=(shift,), epsabs=0, epsrel=1e-12,
                  points=[np.log(g_hat)])
    ref = np.log(val) - shift - np.sum(np.log(s)) - 0.5 * n * np.log(2 * np.pi)
    assert abs(ll - ref) < 1e-4  # achieved ~1e-6
    ll_scaled = float(gain_marginal_log_likelihood(*(jnp.asarray(v)[None] for v in (1e3 * h, a, s, w)))[0])
    assert abs(ll_scaled - ll) < 1e-9


def _truth_conditions(sw):
    """(k,) Conditions of the generator's truth, one per (wave, p) of the sweeps in their order, and the sweep ->
    row map."""
    keys = list(dict.fromkeys(sw.sweep_key(j)[:2] for j in range(sw.n_sweeps)))
    cond = Condition(is_p=jnp.asarray([1.0 if w == "P" else 0.0 for w, _ in keys]),
                     p=jnp.asarray([p for _, p in keys]),
                     modulus0=jnp.asarray([sw.rho * reconstructed_v0(w, p) ** 2 for w, p in keys]),
                     omega=jnp.ones(len(keys)), alpha=jnp.asarray([reconstructed_alpha(p) for _, p in keys]),
                     rho=sw.rho, L=sw.L)
    rows = np.asarray([keys.index(sw.sweep_key(j)[:2]) for j in range(sw.n_sweeps)])
    return cond, rows


@pytest.mark.parametrize("slope", [0.0, RISING_SLOPE])
def test_curves_equal_the_numpy_generator(cheap, slope):
    """At the generator's truth, the likelihood's curve h at every swept frequency is the generator's noise-free
    amplitude u = F / |D| up to one factor per sweep (the gain: F / (k^2 modulus0)), to 1e-12; with a loss rising
    with drive too (the generator's Q0^-1 + c f_hat, the likelihood's rise q_rise = c f_max)."""
    sw, ds = cheap
    clean = generate_dispersive_sweeps(**{**CHEAP, "noise_rel": 0.0}, qinv_slope=slope)
    spec = build_spec(ds, "closed", alpha_law="free", likelihood="sweeps", sweeps=clean, rising_loss=slope > 0)
    sd = spec.sweeps
    cond, rows = _truth_conditions(clean)
    assert np.array_equal(rows, sd.cond_idx)
    f_hat = jnp.asarray([t["f_hat"] for t in clean.metadata["generator"]["sweeps"]])
    qinv0 = jnp.full(len(rows), clean.metadata["generator"]["qinv0"])
    h = np.asarray(resonance_shapes(STZParams(), cond, qinv0, sd, f_hat, qinv_rise=slope * sd.f_max))
    ratio = sd.amplitude / h
    w = sd.weight > 0
    for j in range(sd.n_sweeps):
        np.testing.assert_allclose(ratio[j][w[j]], ratio[j][w[j]].mean(), rtol=1e-12)


def test_the_sweep_likelihood_takes_the_closed_form_only(cheap):
    sw, ds = cheap
    spec = build_spec(ds, "closed", alpha_law="free", likelihood="sweeps", sweeps=sw)
    with pytest.raises(ValueError, match="closed-form modulus at each swept frequency"):
        ModelSpec(spec.data, make_forward("nonlinear"), spec.priors, "free", spec.sweeps)
    with pytest.raises(ValueError, match="needs the raw resonance sweeps"):
        build_spec(ds, "closed", likelihood="sweeps")
    with pytest.raises(ValueError, match="model 'closed' only"):
        run_calibration(ds, CalibrationConfig(model="nonlinear", likelihood="sweeps"), sweeps=sw)
    # the report's advice, where the closed form misfits or leaves its validity, names a run that exists
    from stzjax.calibration.report import other_models_advice, validity_advice

    for advice in (other_models_advice(spec), validity_advice(spec)):
        assert "`--likelihood extracted --model auto`" in advice
    assert build_spec(ds, CalibrationConfig(likelihood="extracted", model="closed")).sweeps is None


@pytest.mark.long  # a MAP of its own (~65 s cold): make examples (CI runs both)
def test_cheapest_set_is_recovered(cheap):
    """The cheapest raw-sweep set, by the sweep likelihood: the MAP and the Laplace approximation there (2000 draws)
    put every truth (chi0, chi1_S, chi1_P, log10 p0, log10 alpha, log10 Q0^-1) within 4 sd, and the fit checks at
    those draws pass. NUTS on this set, and on 20 sets far from the paper's, is benchmarks/sweep_coverage.py's."""
    sw, _ = cheap
    ds, _ = sweeps_to_dataset(sw, fit_sweeps(sw))
    gen = sw.metadata["generator"]
    spec = build_spec(ds, "closed", alpha_law="free", likelihood="sweeps", sweeps=sw)
    m = fit_map(spec, n_restarts=2, n_global=64)  # every restart reaches one mode on this design; a small compile
    assert m.best_at_mode
    draws = laplace_draws(m, 2000, seed=1)
    truth = {k: gen["params"][k] for k in ("chi0", "chi1_S", "chi1_P", "log10_p0")}
    truth["log10_alpha"] = np.log10(gen["alpha_per_s"])
    truth["log10_Qinv0"] = np.full(len(spec.data.diss_rows), np.log10(gen["qinv0"]))
    z = []
    for k, v in truth.items():
        x = np.asarray(draws[k]).reshape((-1,) + np.shape(v))
        z += list(np.atleast_1d((x.mean(0) - v) / x.std(0)))
    assert np.max(np.abs(z)) < 4.0, z  # achieved max |z| 1.5
    fit = sweep_fit_checks(spec, {k: v[None] for k, v in draws.items()})
    assert fit.ok, fit.verdict()
    assert len(fit.curves) == sw.n_sweeps and fit.residuals["sweep"].size == len(sw.f_hz)


def test_cli_says_what_the_sweep_likelihood_needs(cheap, tmp_path):
    from stzjax import cli
    from stzjax.data import write_sweeps

    with pytest.raises(SystemExit, match="give them with --sweeps"):
        cli.main(["calibrate", "--likelihood", "sweeps", "--out", str(tmp_path / "a")])
    write_sweeps(tmp_path / "sw", cheap[0])
    with pytest.raises(SystemExit, match="model 'closed' only"):
        cli.main(["calibrate", "--sweeps", str(tmp_path / "sw"), "--likelihood", "sweeps", "--model", "nonlinear",
                  "--out", str(tmp_path / "b")])


def test_a_gain_per_sweep_changes_the_log_density_by_a_constant(cheap):
    """With the drive mapping "constant" (amplitude in volts, f_hat = c * drive_level), a transducer gain of its own on
    every sweep (amplitude and sigma times g_j) moves the log density by the same constant, -sum n_j log g_j, at every
    parameter value: the gain is integrated out, so it cannot bias the calibration."""
    import dataclasses

    from numpyro.infer import Predictive
    from numpyro.infer.util import log_density

    sw, ds = cheap
    meta = {**sw.metadata, "drive_mapping": {"kind": "constant", "f_hat_per_drive_level": 1e-6}}
    volts = dataclasses.replace(sw, metadata=meta, amplitude_unit="V")
    g = np.exp(np.random.default_rng(5).normal(0.0, 2.0, sw.n_sweeps))[sw.sweep]
    gained = dataclasses.replace(volts, amplitude=volts.amplitude * g, sigma=volts.sigma * g)
    specs = [build_spec(ds, "closed", alpha_law="free", likelihood="sweeps", sweeps=x) for x in (volts, gained)]
    draws = Predictive(specs[0].model, num_samples=3)(jax.random.PRNGKey(2))
    diffs = []
    for i in range(3):
        v = {k: x[i] for k, x in draws.items() if k != "n_failed" and not k.startswith(("log10_alpha", "log10_Qinv0",
                                                                                         "ln_modulus0"))}
        lp = [float(log_density(s.model, (), {}, v)[0]) for s in specs]
        diffs.append(lp[0] - lp[1])
    n_log_g = float(np.sum(np.log(g)))
    np.testing.assert_allclose(diffs, n_log_g, rtol=1e-9)


@pytest.mark.long  # two MAPs of their own (~40 s each): make examples (CI runs both)
def test_a_loss_rising_with_drive_is_caught_and_then_fitted():
    """Sweeps with a non-STZ loss that rises with drive (generate_dispersive_sweeps qinv_slope): the sweep likelihood
    without the rising loss puts alpha tens of sd off and its fit checks fail (the verdict catches the missing
    term); with `rising_loss` every truth, the rise included, is within 4 sd of the Laplace posterior at the MAP and
    the checks pass. Measured: without, log10 alpha z -28.6 and -18.8, checks fail; with, max |z| 1.7 (the rise
    1.6), checks pass, the log density 144 nats higher."""
    sw = generate_dispersive_sweeps(qinv_slope=RISING_SLOPE, **CHEAP)
    ds, _ = sweeps_to_dataset(sw, fit_sweeps(sw))
    gen = sw.metadata["generator"]
    assert gen["qinv_slope"] == RISING_SLOPE
    truth = {k: gen["params"][k] for k in ("chi0", "chi1_S", "chi1_P", "log10_p0")}
    truth["log10_alpha"] = np.log10(gen["alpha_per_s"])
    results = {}
    for rising in (False, True):
        spec = build_spec(ds, "closed", alpha_law="free", likelihood="sweeps", sweeps=sw, rising_loss=rising)
        m = fit_map(spec, n_restarts=2, n_global=64)
        draws = laplace_draws(m, 2000, seed=1)
        want = dict(truth, **({"qinv_rise": RISING_SLOPE * spec.sweeps.f_max} if rising else {}))
        z = {k: np.atleast_1d((np.asarray(draws[k]).reshape((-1,) + np.shape(v)).mean(0) - v)
                              / np.asarray(draws[k]).reshape((-1,) + np.shape(v)).std(0)) for k, v in want.items()}
        fit = sweep_fit_checks(spec, {k: v[None] for k, v in draws.items()})
        results[rising] = (m.log_density, z, fit.ok)
    (ll_without, z_without, ok_without), (ll_with, z_with, ok_with) = results[False], results[True]
    assert not ok_without and np.max(np.abs(z_without["log10_alpha"])) > 8.0, z_without
    assert ok_with and max(float(np.max(np.abs(v))) for v in z_with.values()) < 4.0, z_with
    assert ll_with - ll_without > 50.0  # a separation: achieved 144 nats
    with pytest.raises(ValueError, match="rising_loss .* likelihood 'sweeps'"):
        CalibrationConfig(rising_loss=True)
