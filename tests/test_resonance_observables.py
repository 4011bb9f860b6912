"""What a resonance shows (issue 25 items 2 and 3): each level at its own resonance, whose frequency gives the softening,
and Q^-1 as the half-power width over the peak frequency.

- identity: a modulus independent of frequency, M'(1 - i q), has the width sqrt(1 + q) - sqrt(1 - q) exactly;
- independent computation: on the closed form's dispersive modulus, scipy's brentq (peak: the root of the slope of
  |D|^2 from its analytic derivative; half-power points) on the exact |k^2 mu*(w) - rho w^2| gives the same width and
  peak;
- the element: the table's width equals the direct solves' within the table's accuracy; the baseline adds to the
  width to first order; gradients equal finite differences;
- the data: q_inverse_observable is checked by name, the calibration's dissipation points use the width only where
  the metadata say so, and the report says how Q^-1 was read;
- independent computation: the resonance-frequency softening, (w_r(f) / w_r(0))^2 - 1, equals the ratio of the peaks
  scipy finds on the closed form's exact resonance; extract names it for sweeps whose metadata do not.
"""

from __future__ import annotations

import dataclasses
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from stzjax import closed_form as cf
from stzjax import resonator as rz
from stzjax.forward import make_forward, resonance_q_inverse
from stzjax.params import STZParams, reconstructed_condition

PARAMS = STZParams()


def test_width_of_a_constant_modulus_is_its_exact_formula():
    """G = (a M' - nu^2)^2 + (a M' q)^2 peaks at nu^2 = a M' and falls to half at nu^2 = a M' (1 -+ q): the width
    over the peak is sqrt(1 + q) - sqrt(1 - q), for any q < 1 (the polynomial through constant samples is exact)."""
    cond = reconstructed_condition("S", 0.141e6)
    for q in (1e-4, 3e-3, 0.03, 0.2):
        storage = 0.97
        omegas, centre, h = rz.width_nodes(cond, storage, q)
        m = jnp.full((omegas.shape[0],), storage * (1.0 - 1j * q))
        width, w_r, ok = rz.half_power_width(cond, centre, h, m)
        assert bool(ok)
        np.testing.assert_allclose(float(width), np.sqrt(1 + q) - np.sqrt(1 - q), rtol=1e-10)
        np.testing.assert_allclose(float(w_r), float(centre), rtol=1e-12)
        # achieved <= 3e-15 relative for both; tol 1e-10 / 1e-12


def _peak(cond, f):
    """The resonance's peak by scipy: the root of d|D|^2/dw = 2 Re(conj(D) dD/dw), D = k^2 mu*(w) - rho w^2, with
    mu* = mu0 (a - i w) / (b - i w), so dD/dw = -i k^2 mu0 (b - a) / (b - i w)^2 - 2 rho w (a root, not a minimum:
    brentq resolves it to 1e-15)."""
    k, rho, mu0 = float(jnp.pi / cond.L), float(cond.rho), float(cond.modulus0)
    a, b = float(cond.alpha), float(cf.beta(PARAMS, cond, f))

    def slope(w):
        d = k**2 * mu0 * (a - 1j * w) / (b - 1j * w) - rho * w * w
        dd = -1j * k**2 * mu0 * (b - a) / (b - 1j * w) ** 2 - 2 * rho * w
        return (np.conj(d) * dd).real

    w_c = float(rz.resonance_omega(PARAMS, cond, f))
    return brentq(slope, 0.97 * w_c, 1.03 * w_c, xtol=1e-15 * w_c, rtol=1e-15)


def _scipy_width(cond, f):
    """Width, peak and tan delta at the peak of |k^2 mu*(w) - rho w^2| by scipy on the closed form's exact modulus."""
    k, rho, mu0 = float(jnp.pi / cond.L), float(cond.rho), float(cond.modulus0)

    def g(w):
        mu = complex(cf.complex_modulus(PARAMS, rz.with_omega(cond, w), f))
        return abs(k**2 * mu - rho * w * w) ** 2 / (k**2 * mu0) ** 2

    w_r = _peak(cond, f)
    q = float(cf.q_inverse(PARAMS, rz.with_omega(cond, w_r), f))
    lo = brentq(lambda w: g(w) - 2 * g(w_r), w_r * (1 - 5 * q), w_r, xtol=1e-15 * w_r)
    hi = brentq(lambda w: g(w) - 2 * g(w_r), w_r, w_r * (1 + 5 * q), xtol=1e-15 * w_r)
    return (hi - lo) / w_r, w_r, q


#: one compiled call for every case (traced condition and drive)
_closed_width = jax.jit(lambda cond, f: resonance_q_inverse(make_forward("closed"), PARAMS, cond, f))


@pytest.mark.parametrize("wave,p,f,alpha_scale", [("S", 0.141e6, 1e-5, 1.0), ("S", 0.071e6, 1e-4, 1.0),
                                                  ("P", 1.131e6, 1e-4, 1.0), ("S", 0.141e6, 3e-5, 10.0),
                                                  ("S", 0.141e6, 3e-5, 0.1)])
def test_closed_form_width_matches_scipy_on_the_dispersive_modulus(wave, p, f, alpha_scale):
    cond = reconstructed_condition(wave, p)
    cond = eqx.tree_at(lambda c: c.alpha, cond, cond.alpha * alpha_scale)
    width, w_r, ok = _closed_width(cond, f)
    ref, ref_w_r, tan_at_peak = _scipy_width(cond, f)
    assert bool(ok)
    np.testing.assert_allclose(float(width), ref, rtol=3e-6)
    np.testing.assert_allclose(float(w_r), ref_w_r, rtol=1e-8)
    # achieved: width 4e-11 .. 3e-7 relative (largest at Q^-1 = 0.044, the degree-4 polynomial's h^5 error), peak
    # <= 5e-9; tol 3e-6 / 1e-8
    # the dispersion is visible: the width differs from tan delta at the peak by more than the check's tolerance
    assert abs(ref / tan_at_peak - 1) > 1e-4  # 1e-4 .. 1.4e-2 over these cases


@pytest.mark.long  # direct element solves at six frequencies per point: make examples
def test_element_width_from_the_table_equals_the_width_from_direct_solves():
    cond = reconstructed_condition("S", 0.141e6)
    f = jnp.array([1e-5, 5e-5])
    # both stress-driven: the element the table holds (under the strain drive the ode element is strain-controlled)
    table, _, ok_t = resonance_q_inverse(make_forward("nonlinear", "table", drive="stress"), PARAMS, cond, f)
    direct, _, ok_d = resonance_q_inverse(make_forward("nonlinear", "ode", drive="stress"), PARAMS, cond, f)
    assert bool(jnp.all(ok_t)) and bool(jnp.all(ok_d))
    np.testing.assert_allclose(np.asarray(table), np.asarray(direct), rtol=1e-5)
    # achieved ~1e-7 relative (the table's accuracy in Q^-1); tol 1e-5


@pytest.mark.long  # a compiled gradient of the width: make examples (CI runs both)
def test_width_baseline_adds_to_first_order_and_gradient_equals_finite_differences():
    cond = reconstructed_condition("S", 0.141e6)
    f = jnp.array([1e-5, 5e-5])
    fwd = make_forward("closed")
    width = jax.jit(lambda params, q0: resonance_q_inverse(fwd, params, cond, f, qinv0=q0)[0])
    # a baseline Q0^-1 is a loss tangent in the modulus: the width grows by Q0^-1 to first order in the loss
    np.testing.assert_allclose(np.asarray(width(PARAMS, 1e-3) - width(PARAMS, 0.0)), 1e-3, rtol=0.05)
    # achieved: O(q) corrections, q ~ 0.01-0.04 here; tol 5 %
    at_chi0 = lambda chi0: width(eqx.tree_at(lambda p: p.chi0, PARAMS, chi0), 0.0)[1]  # noqa: E731
    grad = float(jax.grad(at_chi0)(jnp.asarray(PARAMS.chi0)))
    h = 1e-6
    fd = (float(at_chi0(PARAMS.chi0 + h)) - float(at_chi0(PARAMS.chi0 - h))) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5)  # achieved ~1e-8; tol 1e-5


def test_metadata_names_the_q_inverse_observable_and_the_calibration_reads_it(tmp_path):
    from stzjax.calibration.adapter import stz_params_from
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.fit import paper_start
    from stzjax.calibration.report import q_inverse_reading
    from stzjax.calibration.spec import predict_points
    from stzjax.data import DataError, load_dataset, reconstructed_path, write_dataset
    from stzjax.params import reconstructed_alpha
    from stzjax.synthetic import add_dissipation

    ds = load_dataset(reconstructed_path())
    ds = add_dissipation(ds, PARAMS, reconstructed_alpha(ds.pressures), pressures_Pa=[0.141e6], waves=["S"])
    write_dataset(tmp_path, ds)
    meta_file = tmp_path / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps({**meta, "q_inverse_observable": "width"}))
    with pytest.raises(DataError, match="q_inverse_observable") as e:
        load_dataset(tmp_path)
    assert e.value.file.endswith("metadata.json")
    specs = {}
    for key in (None, "tan_delta", "half_power_width"):
        meta_file.write_text(json.dumps(meta if key is None else {**meta, "q_inverse_observable": key}))
        specs[key] = build_spec(load_dataset(tmp_path), model="closed", alpha_law="free")
    assert "do not say" in q_inverse_reading(specs[None].data)
    assert "tan delta" in q_inverse_reading(specs["tan_delta"].data)
    assert "half-power width" in q_inverse_reading(specs["half_power_width"].data)
    spec = specs["half_power_width"]
    d = spec.data
    values = {k: jnp.asarray(v) for k, v in paper_start(spec).items()}
    values["log10_Qinv0"] = jnp.full(len(d.diss_rows), np.log10(5e-3))
    tan = predict_points(specs["tan_delta"], values, d.cond_idx, d.f)
    width = predict_points(spec, values, d.cond_idx, d.f)
    diss = d.family_slice("diss")
    np.testing.assert_array_equal(np.asarray(width.softening), np.asarray(tan.softening))
    cond = jax.tree.map(lambda x: x[d.cond_idx[diss]], d.conditions(10.0 ** values["log10_alpha"]))
    expect, _, ok = resonance_q_inverse(spec.forward, stz_params_from(values), cond, d.f[diss], qinv0=5e-3)
    assert bool(jnp.all(ok))
    np.testing.assert_allclose(np.asarray(width.q_inverse[diss]), np.asarray(expect), rtol=1e-12)
    assert np.max(np.abs(np.asarray(width.q_inverse[diss] / tan.q_inverse[diss]) - 1)) > 1e-3
    with pytest.raises(ValueError, match="family"):
        predict_points(spec, values, d.cond_idx[:3], d.f[:3])


def _closed_resonance(rows, f):
    from stzjax.calibration.adapter import resonance_predictions

    return resonance_predictions(make_forward("closed"), PARAMS, rows, f, np.zeros(4, int))


#: one compiled call for every case
_closed_resonance = jax.jit(_closed_resonance)


@pytest.mark.parametrize("wave,p", [("S", 0.141e6), ("P", 1.131e6), ("S", 0.071e6)])
def test_resonance_softening_is_the_ratio_of_the_peaks_scipy_finds(wave, p):
    cond = reconstructed_condition(wave, p)
    rows = jax.tree.map(lambda x: jnp.asarray(x)[None], cond)
    f = jnp.array([1e-6, 1e-5, 3e-5, 1e-4])
    pred = _closed_resonance(rows, f)
    assert bool(jnp.all(pred.ok))


    ref = np.array([(_peak(cond, float(x)) / _peak(cond, 0.0)) ** 2 - 1 for x in f])
    np.testing.assert_allclose(np.asarray(pred.softening), ref, rtol=1e-6, atol=1e-9)
    # achieved <= 4.4e-9 absolute, 1.5e-7 relative (the degree-4 polynomial over a band of up to +-34 %); tol 1e-6 + 1e-9
    # it is not Eq. 8 at the fundamental: they differ by more than the tolerance at the strongest drive
    eq8 = np.asarray(cf.softening(PARAMS, cond, f))
    assert abs(ref[-1] - eq8[-1]) > 1e-4


def test_extract_names_what_sweeps_measure_unless_the_sweeps_do():
    from stzjax.extract import fit_sweeps, sweeps_to_dataset
    from stzjax.synthetic import generate_sweeps

    sw = generate_sweeps(pressures_Pa=(0.141e6,), waves=("S",), levels=(1e-6, 1e-5, 1e-4), n_freq=21)
    assert sw.metadata["softening_observable"] == "storage" and sw.metadata["q_inverse_observable"] == "tan_delta"
    fits = fit_sweeps(sw)
    ds, _ = sweeps_to_dataset(sw, fits)
    assert ds.metadata["softening_observable"] == "storage" and ds.metadata["q_inverse_observable"] == "tan_delta"
    bare = dataclasses.replace(sw, metadata={k: v for k, v in sw.metadata.items()
                                             if k not in ("softening_observable", "q_inverse_observable")})
    ds, _ = sweeps_to_dataset(bare, fits)
    assert ds.metadata["softening_observable"] == "resonance_frequency"
    assert ds.metadata["q_inverse_observable"] == "half_power_width"
    assert ds.metadata["v0_state"] == "reference"


def test_calibration_of_resonance_data_evaluates_each_point_at_its_own_resonance(tmp_path):
    from numpyro.infer.util import log_density

    from stzjax.calibration.adapter import resonance_predictions, stz_params_from
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.fit import paper_start
    from stzjax.calibration.spec import predict_points
    from stzjax.data import load_dataset, reconstructed_path, write_dataset

    write_dataset(tmp_path, load_dataset(reconstructed_path()))
    meta_file = tmp_path / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps({**meta, "softening_observable": "resonance_frequency"}))
    spec = build_spec(load_dataset(tmp_path), model="closed", alpha_law="free")
    d = spec.data
    assert d.resonance_softening
    values = {k: jnp.asarray(v) for k, v in paper_start(spec).items()}
    got = predict_points(spec, values, d.cond_idx, d.f)
    cond = d.conditions(10.0 ** values["log10_alpha"])
    want = resonance_predictions(spec.forward, stz_params_from(values), cond, d.f, d.cond_idx)
    assert bool(jnp.all(got.ok))
    for field in ("softening", "compaction", "q_inverse"):
        np.testing.assert_allclose(np.asarray(getattr(got, field)), np.asarray(getattr(want, field)), rtol=1e-12)
    assert np.isfinite(float(log_density(spec.model, (), spec.observed, values)[0]))
