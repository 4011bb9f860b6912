"""Dissipation (internal friction Q^-1) as an observable: closed form, element, table, data family, likelihood.

- identity: the closed form's Q^-1 is -Im mu* / Re mu* of its complex modulus;
- identity: the element's Q^-1 equals its energy loss per cycle, the area of the stress-strain loop integrated
  from the loop's samples (stzjax.solve.loop), over pi s_hat^2 J' (the stored-energy part);
- limits: at small drive the nonlinear element's and the table's Q^-1 reach the closed form's;
- gradients of Q^-1 (closed form and table) equal central finite differences;
- dissipation.csv: round trip, every bad value named by file, column and row;
- the calibration model: the likelihood sees dissipation, with a per-condition baseline.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import closed_form as cf
from stzjax.data import DataError, load_dataset, reconstructed_path, write_dataset
from stzjax.synthetic import add_dissipation, regenerate
from stzjax.forward import observables
from stzjax.params import STZParams, reconstructed_alpha, reconstructed_condition
from stzjax.solve import loop

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_dissipation")

PARAMS = STZParams()


def test_closed_form_q_inverse_is_the_loss_tangent_of_the_complex_modulus():
    cond = reconstructed_condition("S", 0.141e6)
    f = jnp.geomspace(1e-7, 1e-4, 13)
    for alpha in (1e3, 1e5, 1e7):  # alpha/w from ~0.02 to ~200
        c = reconstructed_condition("S", 0.141e6, alpha=alpha)
        mu = cf.complex_modulus(PARAMS, c, f)
        np.testing.assert_allclose(cf.q_inverse(PARAMS, c, f), -jnp.imag(mu) / jnp.real(mu), rtol=1e-12)
        # achieved ~2e-16 relative (two algebraically equal forms); tol 1e-12
    assert np.all(np.asarray(cf.q_inverse(PARAMS, cond, f)) > 0)


#: the stress drive in make test, the strain drive's loops (a compile of their own) in make examples
@pytest.mark.parametrize("drive", [pytest.param("strain", marks=pytest.mark.long), "stress"])
@pytest.mark.parametrize("wave,p,f", [("S", 0.141e6, 2e-5), ("P", 0.566e6, 6e-5), ("S", 0.071e6, 5e-5)])
def test_element_q_inverse_equals_its_energy_loss_per_cycle(wave, p, f, drive):
    """Q^-1 = (loop area) / (pi x_hat y'_hat), x the driven variable (s for the stress drive, gamma for the strain
    drive) and y'_hat the first harmonic of the other one in phase with it, both from the loop's samples, not from the
    solver's projections: the area as the polygon's (trapezoid rule in gamma, second order: its error
    (2 pi / n)^2 / 6 = 1e-7 relative at n = 8192 intervals), the projection by the periodic trapezoid rule
    (spectrally accurate)."""
    cond = reconstructed_condition(wave, p)
    t, s, gamma, _ = (np.asarray(x) for x in loop(PARAMS, cond, f, drive=drive, n=8193))
    area = np.sum(0.5 * (s[1:] + s[:-1]) * np.diff(gamma))  # oint s dgamma, J/m^3
    phase = 2 * np.pi * t / t[-1]
    driven_hat = float(cf.stress_amplitude(cond, f)) if drive == "stress" else f
    other = gamma if drive == "stress" else s
    in_phase = 2 * np.mean(other[:-1] * np.sin(phase[:-1]))  # first harmonic of the response in phase with the drive
    q_loop = area / (np.pi * driven_hat * in_phase)
    q_model = float(observables(PARAMS, cond, f, "nonlinear", "ode", drive=drive).q_inverse)
    assert q_model > 0
    np.testing.assert_allclose(q_model, q_loop, rtol=5e-7)
    # achieved 9.8e-8 in all three cases (stress drive), the polygon area's quadrature error (2049 samples: 1.57e-6,
    # 16x more, as O(n^-2) says); tol 5e-7 (5x)


def test_small_drive_limit_is_the_closed_form():
    """At f -> 0 the element is linear: the nonlinear element (ode and table) reaches the closed form's Q^-1 with a
    deviation that falls like x_hat^2 (so f^2)."""
    cond = reconstructed_condition("S", 0.141e6)
    devs = []
    for f in (1e-7, 1e-6):
        q_closed = float(cf.q_inverse(PARAMS, cond, f))
        q_ode = float(observables(PARAMS, cond, f, "nonlinear", "ode").q_inverse)
        q_table = float(observables(PARAMS, cond, f, "nonlinear").q_inverse)
        devs.append(abs(q_ode / q_closed - 1))
        np.testing.assert_allclose(q_table, q_ode, rtol=1e-6)  # achieved 3e-10 (table L_s, 5e-5 in log); tol 1e-6
    assert devs[1] < 1e-3  # achieved 1.3e-5 at f = 1e-6 (x_hat ~ 0.03); tol 1e-3
    # quadratic in f: one decade of f, two decades of deviation (achieved ratio ~100)
    assert 30 < devs[1] / devs[0] < 300, devs


def test_q_inverse_gradients_equal_finite_differences():
    cond = reconstructed_condition("P", 0.283e6)
    f = 3e-5

    def q(chi0, log_alpha, model):
        params = STZParams(chi0=chi0)
        c = eqx.tree_at(lambda c: c.alpha, cond, 10.0**log_alpha)
        return observables(params, c, f, model).q_inverse

    x0 = (0.065, float(np.log10(cond.alpha)))
    for model in ("closed", "nonlinear"):
        g = jax.grad(q, argnums=(0, 1))(*x0, model)
        for i, h in ((0, 1e-6), (1, 1e-5)):
            up = list(x0)
            dn = list(x0)
            up[i] += h
            dn[i] -= h
            fd = (float(q(*up, model)) - float(q(*dn, model))) / (2 * h)
            np.testing.assert_allclose(float(g[i]), fd, rtol=1e-5)
            # achieved 1e-9 .. 3e-7 relative (central differences, O(h^2) + roundoff/h); tol 1e-5


@pytest.fixture(scope="module")
def with_dissipation():
    ds = load_dataset(reconstructed_path())
    return add_dissipation(ds, PARAMS, reconstructed_alpha(ds.pressures))


def test_dissipation_file_round_trips_and_regenerates(tmp_path, with_dissipation):
    ds = with_dissipation
    assert len(ds.dissipation) == len(ds.softening)
    write_dataset(tmp_path, ds)
    back = load_dataset(tmp_path)
    assert back == ds
    # the generator's settings rebuild the values: the model to last-bit rounding, the noise exactly
    again = regenerate(back.metadata)
    np.testing.assert_allclose(again.dissipation.value, ds.dissipation.value, rtol=1e-13, atol=0)
    # achieved 0 (same machine); tol 1e-13 for another CPU's transcendental rounding
    # the truth it was made from: baseline + closed-form Q^-1, within 5 noise sd everywhere
    cond = jax.tree_util.tree_map(lambda x: x[ds.dissipation.cond_idx],
                                  ds.make_conditions(reconstructed_alpha(ds.pressures)))
    truth = 5e-3 + np.asarray(cf.q_inverse(PARAMS, cond, jnp.asarray(ds.dissipation.f_hat)))
    assert np.max(np.abs(ds.dissipation.value - truth) / ds.dissipation.sigma) < 5


@pytest.mark.parametrize("cell,why", [("150", "not Q"), ("-0.01", "(0, 1)"), ("0", "(0, 1)"), ("nan", "")])
def test_bad_qinv_is_named_by_file_column_and_row(tmp_path, with_dissipation, cell, why):
    write_dataset(tmp_path, with_dissipation)
    path = tmp_path / "dissipation.csv"
    lines = path.read_text().splitlines()
    cols = lines[3].split(",")
    cols[3] = cell
    lines[3] = ",".join(cols)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as e:
        load_dataset(tmp_path)
    assert e.value.column == "Qinv" and e.value.row == 3 and e.value.file.endswith("dissipation.csv")
    assert why in str(e.value)


def test_dissipation_missing_column_and_unknown_condition(tmp_path, with_dissipation):
    write_dataset(tmp_path, with_dissipation)
    path = tmp_path / "dissipation.csv"
    text = path.read_text()
    path.write_text(text.replace("Qinv", "Q", 1))
    with pytest.raises(DataError, match="Qinv"), pytest.warns(UserWarning, match="unknown column"):
        load_dataset(tmp_path)
    path.write_text(text.replace("\nS,0.071,", "\nS,0.0711,", 1))
    with pytest.raises(DataError, match="no condition") as e:
        load_dataset(tmp_path)
    assert e.value.column == "p_MPa" and e.value.row == 1


def test_model_likelihood_uses_dissipation_with_a_baseline(with_dissipation):
    from numpyro.infer.util import log_density

    from stzjax.calibration.build import build_spec
    from stzjax.calibration.fit import paper_start
    from stzjax.calibration.model import qinv0_coordinate, qinv0_scale
    from stzjax.calibration.spec import latent_sites, predict_points

    spec = build_spec(with_dissipation, model="closed", alpha_law="free")
    assert spec.data.n_diss == len(with_dissipation.dissipation)
    assert "qinv0_coordinate" in latent_sites(spec)
    scale = qinv0_scale(spec.priors, spec.data)
    values = {k: jnp.asarray(v) for k, v in paper_start(spec).items()}
    values["log10_Qinv0"] = jnp.full(len(spec.data.diss_rows), np.log10(5e-3))
    values["qinv0_coordinate"] = qinv0_coordinate(values["log10_Qinv0"], scale)
    obs = spec.observed
    ld = lambda kw: float(log_density(spec.model, (), kw, values)[0])  # noqa: E731
    base = ld(obs)
    # moving one dissipation point by 10 noise sd costs 50 nats (its Normal term alone)
    y = np.array(obs["y_diss"])
    y[7] += 10 * spec.data.sigma_diss[7]
    shifted = ld({**obs, "y_diss": jnp.asarray(y)})
    z0 = (obs["y_diss"][7] - predict_points(spec, values, spec.data.cond_idx, spec.data.f).q_inverse[
        spec.data.family_slice("diss")][7]) / spec.data.sigma_diss[7]
    np.testing.assert_allclose(base - shifted, 0.5 * ((float(z0) + 10) ** 2 - float(z0) ** 2), rtol=1e-9)
    # achieved 1e-14 relative (the same Normal term); tol 1e-9
    # the baseline is added: the prediction at the baseline's condition moves by exactly Q0^-1's change
    pred = predict_points(spec, values, spec.data.cond_idx, spec.data.f).q_inverse
    v2 = dict(values, log10_Qinv0=values["log10_Qinv0"].at[0].set(np.log10(6e-3)))
    pred2 = predict_points(spec, v2, spec.data.cond_idx, spec.data.f).q_inverse
    moved = np.nonzero(np.abs(np.asarray(pred2 - pred)) > 0)[0]
    np.testing.assert_array_equal(moved, np.nonzero(spec.data.cond_idx == spec.data.diss_rows[0])[0])
    np.testing.assert_allclose(np.asarray(pred2 - pred)[moved], 1e-3, rtol=1e-9)  # achieved 1e-13


def test_baseline_coordinate_keeps_the_half_normal_prior_and_is_linear_in_the_loss_where_the_data_bound_it(
        with_dissipation):
    """The baselines are sampled as t = softplus^-1(Q0^-1 / c) (calibration.model, "Sampled coordinate"): a change
    of coordinate only, so Q0^-1 must still be HalfNormal(scale) a priori, the model's map and
    qinv0_coordinate must be inverses over the prior's range, and near the data's upper bound (Q0^-1 ~ c) the
    coordinate must be linear in Q0^-1 (not the log's super-exponential wall)."""
    import jax
    from numpyro import handlers
    from scipy.stats import halfnorm, kstest

    from stzjax.calibration.build import build_spec
    from stzjax.calibration.model import qinv0_coordinate, qinv0_scale, qinv_baselines

    spec = build_spec(with_dissipation, model="closed", alpha_law="free")
    pr, data = spec.priors, spec.data
    c = qinv0_scale(pr, data)
    # c is the file's sigma per condition (every row of this dataset states it)
    cidx = data.family_cond_idx("diss")
    np.testing.assert_allclose(c, [np.median(data.sigma_diss[cidx == r]) for r in data.diss_rows], rtol=0)

    def one_draw(key):
        tr = handlers.trace(handlers.seed(lambda: qinv_baselines(pr, data), key)).get_trace()
        return tr["log10_Qinv0"]["value"][0], tr["qinv0_coordinate"]["value"][0], tr["qinv0_coordinate"]["fn"]

    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    y = np.asarray(jax.vmap(lambda k: one_draw(k)[0])(keys))
    # KS p over 20 seeds of these draws: 0.033 .. 0.99; a wrong Jacobian moves the whole law (p ~ 0)
    prior = halfnorm(scale=pr.qinv0_prior_scale)
    assert kstest(y, lambda v: prior.cdf(10.0 ** v)).pvalue > 1e-3
    # the log density of t is the half-normal's at Q0^-1 = c softplus(t) times dQ/dt = c sigmoid(t)
    _, _, fn = one_draw(keys[0])
    t = jnp.linspace(-25.0, 400.0, 41)[:, None]
    q = c[0] * jax.nn.softplus(t)
    expected = prior.logpdf(np.asarray(q)) + np.log(c[0] * np.asarray(jax.nn.sigmoid(t)))
    np.testing.assert_allclose(np.asarray(fn.log_prob(jnp.broadcast_to(t, (41, len(c)))))[:, 0], expected[:, 0],
                               rtol=1e-10, atol=1e-10)
    # inverse over 12 decades of Q0^-1 (prior +- 6 sd), achieved ~1e-15 relative; tol 1e-10
    logq = np.linspace(-8.5, 3.5, 25)
    tt = qinv0_coordinate(logq, c[0])
    back = np.log10(c[0] * np.asarray(jax.nn.softplus(tt)))
    np.testing.assert_allclose(back, logq, rtol=1e-10)
    # linear in Q0^-1 at and above c (slope -> 1/c), log-like far below it (slope -> 1 / Q0^-1)
    dq = np.diff(10.0 ** logq) / c[0]
    slope = np.diff(np.asarray(tt)) / dq
    assert abs(slope[-1] - 1.0) < 1e-6 and np.all(slope > 0)
