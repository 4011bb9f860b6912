"""Raw resonance sweeps -> softening and dissipation (stzjax.data.sweeps, stzjax.extract).

- the sweep folder round-trips, and its bad input is named by file, column and row;
- on synthetic sweeps (generate_sweeps: the resonator with the closed-form STZ modulus, a baseline loss, 1 % noise)
  the extracted softening (against the condition's reference drive) and Q^-1 equal the generator's own values
  within their propagated sigma: standardized residuals of unit variance;
- the Lorentzian baseline misses the shape of broad peaks (large Q^-1); the resonator model fits them;
- the extracted dataset calibrates: the closed-form MAP from it recovers the generating parameters.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import closed_form as cf
from stzjax.data import DataError, load_dataset
from stzjax.data.sweeps import load_sweeps, write_sweeps
from stzjax.synthetic import generate_sweeps
from stzjax.extract import extract_dataset
from stzjax.params import STZParams, reconstructed_alpha, reconstructed_condition

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_extract")

PARAMS = STZParams()
QINV0 = 5e-3


@pytest.fixture(scope="module")
def sweeps():
    return generate_sweeps(qinv0=QINV0)


@pytest.fixture(scope="module")
def extracted(sweeps, tmp_path_factory):
    out = tmp_path_factory.mktemp("extracted")
    return out, extract_dataset(sweeps, out, figures=False)


def generator_truth(sw, ds):
    """The generator's softening (mu(f)/mu(f_ref) - 1 at the reference resonance) and Q^-1 (STZ + baseline) at the
    dataset's points, computed here from its own definition."""
    k = np.pi / sw.L
    out = {}
    for fam in ("softening", "dissipation"):
        cv = getattr(ds, fam)
        vals = []
        for ci, f in zip(cv.cond_idx, cv.f_hat):
            wave, p, f_ref = ds.conditions.wave[ci], ds.conditions.p[ci], ds.conditions.f_ref[ci]
            c0 = reconstructed_condition(str(wave), float(p))

            def mod(w, f_hat, c0=c0):
                c = eqx.tree_at(lambda c: c.omega, c0, jnp.asarray(w, dtype=float))
                return complex(cf.complex_modulus(PARAMS, c, f_hat)).real, float(cf.q_inverse(PARAMS, c, f_hat))

            lowest = float(min(sw.metadata["generator"]["f_hat_levels"]))
            w = k * float(c0.v0)
            for _ in range(20):
                w = k * np.sqrt(mod(w, lowest)[0] / sw.rho)
            if fam == "softening":
                vals.append(mod(w, f)[0] / mod(w, f_ref)[0] - 1.0)
            else:
                vals.append(mod(w, f)[1] + QINV0)
        out[fam] = np.array(vals)
    return out


def test_sweep_folder_round_trips(sweeps, tmp_path):
    write_sweeps(tmp_path, sweeps)
    back = load_sweeps(tmp_path)
    for name in ("wave", "p", "drive_level", "f_hz", "amplitude", "sigma", "sweep"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sweeps, name))
    assert back.n_sweeps == 54 and back.drive_mapping == {"kind": "strain"}


@pytest.mark.parametrize("edit,column,why", [
    (lambda c: c.__setitem__(3, "0.5"), "f_Hz", "wrong units"),  # below 1 Hz: kHz or a period?
    (lambda c: c.__setitem__(4, "-1e-9"), "amplitude_m", "> 0"),
    (lambda c: c.__setitem__(2, "0"), "drive_level", "> 0"),
    (lambda c: c.__setitem__(1, "nan"), "p_MPa", "NaN"),
])
def test_bad_sweep_rows_are_named(sweeps, tmp_path, edit, column, why):
    write_sweeps(tmp_path, sweeps)
    path = tmp_path / "resonance.csv"
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    edit(cells)
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as e:
        load_sweeps(tmp_path)
    assert e.value.column == column and e.value.row == 5 and why in str(e.value)


def test_strain_mapping_needs_a_displacement(sweeps, tmp_path):
    write_sweeps(tmp_path, sweeps)
    path = tmp_path / "resonance.csv"
    path.write_text(path.read_text().replace("amplitude_m", "amplitude_V", 1))
    with pytest.raises(DataError, match="amplitude_m"):
        load_sweeps(tmp_path)


def test_extracted_curves_equal_the_generator_within_their_sigma(sweeps, extracted):
    out, res = extracted
    ds = load_dataset(out)  # what was written is what is read
    assert ds == res["dataset"]
    assert len(ds.softening) == 48 and len(ds.dissipation) == 54
    assert np.all(ds.conditions.f_ref > 0)
    fits = res["fits"]["resonator"]
    assert np.all(fits.converged)
    # the resonator model is the generator's shape: chi-square per degree of freedom ~ 1 (38 dof: 0.6..1.5)
    assert np.all((fits.chi2_red > 0.5) & (fits.chi2_red < 1.8)), fits.chi2_red  # achieved 0.60 .. 1.45
    truth = generator_truth(sweeps, ds)
    for fam in ("softening", "dissipation"):
        cv = getattr(ds, fam)
        z = (cv.value - truth[fam]) / cv.sigma
        # unit-variance residuals: the propagated sigma (fit covariance + the f_hat error's effective variance)
        # is honest. 48 / 54 points: mean z^2 within 0.5..1.6 (chi-square 1 % .. 99 % is ~0.6..1.5), |z| < 4.5
        # achieved mean z^2 1.19 (softening) and 1.09 (Q^-1), max |z| 3.0 and 2.7
        assert 0.5 < np.mean(z**2) < 1.6 and np.max(np.abs(z)) < 4.5, (fam, np.mean(z**2), np.max(np.abs(z)))


def test_lorentzian_baseline_misses_broad_peaks(extracted):
    _, res = extracted
    res_fit, lor = res["fits"]["resonator"], res["fits"]["lorentzian"]
    big = res_fit.q_inverse > 0.05
    assert np.any(big)
    # the Lorentzian misses the resonator's shape at the broad peaks: chi-square per dof 6.5 .. 19 there (achieved)
    # against 0.76 .. 1.41 for the resonator model; the test asks for 3x
    assert np.min(lor.chi2_red[big]) > 3 * np.max(res_fit.chi2_red[big])
    # yet over +-2 half-widths its Q^-1 stays within 1.7 resonator sd of the resonator's (achieved 0.5 .. 1.7 sd at
    # 1 % noise): the shape, not the width, is what it gets wrong here; tol 3 sd
    assert np.all(np.abs(lor.q_inverse[big] - res_fit.q_inverse[big]) < 3 * res_fit.sd_q_inverse[big])


@pytest.mark.long  # compiles its own calibration or solves (20-100 s on a cold JAX cache): `make examples` (CI)
def test_extracted_dataset_calibrates_to_the_generating_parameters(extracted):
    """sweeps -> extract -> calibrate (the closed-form MAP and its Laplace sd, free alpha law): the generating alpha
    at every pressure, chi0, chi1_S and chi1_P within 4 Laplace sd (the full NUTS pipeline runs in
    tests/test_scripts.py). The extraction's metadata makes the model compare like with like (storage-modulus
    softening, v0 of the reference state); without it the same MAP is off by 3.4 .. 6 sd in alpha and 9 .. 15 sd in
    chi1 (as measured when those conventions were missing)."""
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.fit import fit_map
    from stzjax.design import laplace_draws

    out, _ = extracted
    ds = load_dataset(out)
    assert ds.metadata["softening_observable"] == "storage" and ds.metadata["v0_state"] == "reference"
    spec = build_spec(ds, model="closed", alpha_law="free")
    m = fit_map(spec, n_restarts=8, seed=0)
    sd = {k: np.std(v, axis=0) for k, v in laplace_draws(m, 2000).items()}
    # Statistical (the sweeps' noise seed): over noise seeds 0-19 (benchmarks/results/statistical_margins.json,
    # "extract") the 120 z have sd 1.00 and |z| <= 3.36; the bound 4 is >= 3.2 of their sd from the most offset
    # parameter's mean (chi0, mean -0.64)
    z = (np.asarray(m.values["log10_alpha"]) - np.log10(reconstructed_alpha(ds.pressures))) / sd["log10_alpha"]
    assert np.all(np.abs(z) < 4), z  # achieved 0.07, 0.34, 1.4 sd (sd 0.0014 .. 0.0018 dex)
    for name, truth in (("chi0", PARAMS.chi0), ("chi1_S", PARAMS.chi1_S), ("chi1_P", PARAMS.chi1_P)):
        z = (float(m.values[name]) - truth) / sd[name]
        assert abs(z) < 4, (name, z)  # achieved -1.5, 1.5, 2.6 sd (sd ~4e-5)


def _values_and_spec(ds):
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.fit import paper_start

    spec = build_spec(ds, model="closed", alpha_law="free")
    return spec, {k: jnp.asarray(v) for k, v in paper_start(spec).items()}


def _rows(cond, idx):
    return type(cond)(**{k: getattr(cond, k)[idx] for k in cond.__dataclass_fields__})


def test_softening_against_a_reference_drive_enters_the_model(extracted):
    """conditions.csv f_hat_ref (with Eq. 8's wave-speed softening and v0 = the unrelaxed modulus's, the defaults):
    the model's softening is mu(f)/mu(f_ref) - 1, computed here from the closed form."""
    import dataclasses

    from stzjax.calibration.spec import predict_points

    out, _ = extracted
    full = load_dataset(out)
    ds = dataclasses.replace(full, metadata={k: v for k, v in full.metadata.items()
                                             if k not in ("softening_observable", "v0_state")})
    spec, values = _values_and_spec(ds)
    d = spec.data
    got = np.asarray(predict_points(spec, values, d.cond_idx, d.f).softening)[d.family_slice("soft")]
    cond = ds.make_conditions(10.0 ** np.asarray(values["log10_alpha"]))
    rows = d.family_cond_idx("soft")
    ratio = lambda f: np.asarray(cf.modulus_ratio(PARAMS, _rows(cond, rows), f))  # noqa: E731
    want = ratio(d.family_f("soft")) / ratio(ds.conditions.f_ref[rows]) - 1.0
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)  # achieved 4e-14 relative (same closed form)
    # without the reference the model would compare against f -> 0: a different number, by ~s(f_ref)
    assert np.max(np.abs(np.asarray(cf.softening(PARAMS, _rows(cond, rows), d.family_f("soft"))) - want)) > 1e-5


def test_storage_softening_with_the_reference_states_v0(extracted):
    """The extracted data's conventions: modulus0 solves rho v0^2 = Re mu*(f_ref; modulus0) (here by scipy's brentq
    on Re of the complex modulus, not the model's fixed point on ratio / (1 + Q^-2)) and the softening is
    Re mu*(f) / Re mu*(f_ref) - 1."""
    from scipy.optimize import brentq

    from stzjax.calibration.spec import predict_points

    out, _ = extracted
    ds = load_dataset(out)
    spec, values = _values_and_spec(ds)
    d = spec.data
    got = np.asarray(predict_points(spec, values, d.cond_idx, d.f).softening)[d.family_slice("soft")]
    cond = ds.make_conditions(10.0 ** np.asarray(values["log10_alpha"]))
    params = STZParams(chi0=float(values["chi0"]), chi1_S=float(values["chi1_S"]), chi1_P=float(values["chi1_P"]),
                       log10_p0=float(values["log10_p0"]))
    want = []
    for i, f in zip(d.family_cond_idx("soft"), d.family_f("soft")):
        c = _rows(cond, np.array([i]))
        storage = lambda m, ff, c=c: float(np.real(cf.complex_modulus(  # noqa: E731
            params, eqx.tree_at(lambda x: x.modulus0, c, jnp.asarray([m])), ff))[0])
        target = float(c.modulus0[0])
        m0 = brentq(lambda m: storage(m, ds.conditions.f_ref[i]) - target, target, 2 * target, xtol=1e-12 * target)
        want.append(storage(m0, f) / storage(m0, ds.conditions.f_ref[i]) - 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-13)  # achieved ~1e-12 relative; tol 1e-8


def test_bad_reference_drive_is_named(extracted, tmp_path):
    out, _ = extracted
    import shutil

    shutil.copytree(out, tmp_path / "ds")
    path = tmp_path / "ds" / "conditions.csv"
    lines = path.read_text().splitlines()
    cells = lines[2].split(",")
    cells[4] = "2.5"
    lines[2] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as e:
        load_dataset(tmp_path / "ds")
    assert e.value.column == "f_hat_ref" and e.value.row == 2 and "reference drive" in str(e.value)


@pytest.mark.long  # compiles its own calibration or solves (20-100 s on a cold JAX cache): `make examples` (CI)
@pytest.mark.parametrize("with_compaction", [True, False])
def test_drive_known_up_to_a_factor_is_fitted(tmp_path, with_compaction):
    """metadata f_hat_scale_sd_dex (a per-setup drive constant known to 0.3 dex, e.g. drive_mapping 'constant' with
    sd_dex): the files' f_hat are the shipped ones divided by 1.3; the calibration fits the factor. Compaction pins it
    (achieved 0.1143 +- 0.015 against log10 1.3 = 0.1139); the closed-form softening alone cannot, since chi sees
    (p0/p)^(1/6) f only (achieved sd 0.26 against the prior's 0.3: the posterior is the prior's)."""
    import json

    from stzjax.calibration.build import build_spec
    from stzjax.calibration.fit import fit_map
    from stzjax.data import reconstructed_path
    from stzjax.design import laplace_draws

    from stzjax.data import write_dataset

    write_dataset(tmp_path, load_dataset(reconstructed_path()))
    for name in ("softening.csv", "compaction.csv"):
        lines = (tmp_path / name).read_text().splitlines()
        rows = [lines[0]] + [",".join(c[:2] + [repr(float(c[2]) / 1.3)] + c[3:]) for c in (ln.split(",") for ln in lines[1:])]
        (tmp_path / name).write_text("\n".join(rows) + "\n")
    if not with_compaction:
        (tmp_path / "compaction.csv").unlink()
    meta = json.loads((tmp_path / "metadata.json").read_text())
    (tmp_path / "metadata.json").write_text(json.dumps({**meta, "f_hat_scale_sd_dex": 0.3}))
    spec = build_spec(load_dataset(tmp_path), model="closed")
    m = fit_map(spec, n_restarts=8)
    sd = float(np.std(laplace_draws(m, 1000)["log10_f_hat_scale"]))
    if with_compaction:
        assert abs(float(m.values["log10_f_hat_scale"]) - np.log10(1.3)) < 4 * sd and sd < 0.05, (m.values, sd)
    else:
        assert sd > 0.15, sd  # not identified: about the prior's 0.3
