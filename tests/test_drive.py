"""f_hat as the in-sample strain amplitude (issue 25 item 1): the forward models' drive convention, each model against
an evaluation that shares nothing with it but the equations, and the dataset metadata that name the convention."""

from __future__ import annotations

import json
import shutil

import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import closed_form as cf
from stzjax.calibration import build_spec
from stzjax.data import DataError, load_dataset, reconstructed_path
from stzjax.forward import make_forward
from stzjax.params import STZParams, reconstructed_alpha, take_rows
from stzjax.results import Result
from stzjax.solve import steady_state_batch

PARAMS = STZParams()
#: one worker runs the whole file (make test: --dist loadgroup): its module fixture is computed once
pytestmark = pytest.mark.xdist_group("test_drive")


@pytest.fixture(scope="module")
def strongest_points():
    """The shipped reconstruction's softening points at 0.071 MPa, S (the largest x_hat of the set): cond rows, f,
    sigma."""
    ds = load_dataset(reconstructed_path())
    cond = ds.make_conditions(reconstructed_alpha(ds.pressures))
    tab = ds.softening
    row = [i for i in range(len(ds.conditions)) if ds.conditions.wave[i] == "S" and ds.conditions.p[i] == 71000.0]
    sel = np.asarray(tab.cond_idx) == row[0]
    return take_rows(cond, np.asarray(tab.cond_idx)[sel]), jnp.asarray(tab.f_hat[sel]), np.asarray(tab.sigma[sel])


def test_every_model_takes_f_as_the_strain_by_default(strongest_points):
    """The default drive is the strain, for make_forward and for a dataset that does not say (metadata
    drive_amplitude); the stress drive is a named option that changes the nonlinear softening by many noise sd at the
    strongest drive, so the convention is applied, not only recorded."""
    cond, f, sigma = strongest_points
    assert make_forward("nonlinear").drive == "strain" and make_forward("closed").drive == "strain"
    strain = make_forward("nonlinear")(PARAMS, cond, f)
    stress = make_forward("nonlinear", drive="stress")(PARAMS, cond, f)
    assert np.all(np.asarray(strain.result) == Result.OK) and np.all(np.asarray(stress.result) == Result.OK)
    # measured 21 sd at f = 1e-4 (the reconstruction's worst point, as in benchmarks/results/drive_convention.json)
    assert np.max(np.abs(np.asarray(strain.softening - stress.softening)) / sigma) > 5.0
    with pytest.raises(ValueError, match="unknown drive 'force'"):
        make_forward("closed", drive="force")


@pytest.mark.long  # 13 strain-controlled direct solves (~25 s cold): make examples (CI runs both)
def test_table_strain_drive_matches_the_strain_controlled_element(strongest_points):
    """The table's root (the stress-driven element at the stress whose first-harmonic strain is f) against the
    strain-controlled element gamma = f sin(w t) (a direct diffrax solve with its own equations, drive="strain"):
    they differ only in the harmonics the drive allows, inside the data's noise. And the ode element of the forward
    model is that strain-controlled solve."""
    cond, f, sigma = strongest_points
    table = make_forward("nonlinear")(PARAMS, cond, f)
    direct = steady_state_batch(PARAMS, cond, f, kind="nonlinear", drive="strain")
    assert np.all(np.asarray(direct.result) == Result.OK)
    ref_soft = np.asarray(direct.modulus_ratio / cf.modulus_ratio(PARAMS, cond, 0.0) - 1.0)
    # measured 1.03 sd at f = 1e-4 (this condition holds the whole reconstruction's worst point, drive_convention.json);
    # tol 1.5 sd. The stress drive is 21 sd off there (the test above).
    assert np.max(np.abs(np.asarray(table.softening) - ref_soft) / sigma) < 1.5
    last = np.arange(len(f) - 2, len(f))
    ode = make_forward("nonlinear", "ode")(PARAMS, take_rows(cond, last), f[-2:])
    np.testing.assert_allclose(np.asarray(ode.softening), ref_soft[-2:], rtol=1e-9)


def test_closed_form_strain_drive_is_the_linear_stress_of_the_strain(strongest_points):
    """The closed form's x_hat and m_hat under the strain drive are the stress drive's times |mu*| / modulus0, its
    softening and Q^-1 do not depend on the convention (chi(f) is a function of f), and at small drive the
    nonlinear table under the strain drive meets the closed form under the strain drive (not the stress one)."""
    cond, f, _ = strongest_points
    strain = make_forward("closed")(PARAMS, cond, f)
    stress = make_forward("closed", drive="stress")(PARAMS, cond, f)
    ratio = np.asarray(cf.modulus_magnitude_ratio(PARAMS, cond, cf.chi(PARAMS, cond, f)))
    assert np.all(ratio < 1.0)
    np.testing.assert_allclose(np.asarray(strain.m_hat), np.asarray(stress.m_hat) * ratio, rtol=1e-13)
    np.testing.assert_array_equal(np.asarray(strain.softening), np.asarray(stress.softening))
    np.testing.assert_array_equal(np.asarray(strain.q_inverse), np.asarray(stress.q_inverse))
    small = make_forward("nonlinear")(PARAMS, take_rows(cond, np.array([0])), jnp.asarray([1e-7]))
    closed = make_forward("closed")(PARAMS, take_rows(cond, np.array([0])), jnp.asarray([1e-7]))
    closed_stress = make_forward("closed", drive="stress")(PARAMS, take_rows(cond, np.array([0])), jnp.asarray([1e-7]))
    gap = abs(float(closed_stress.m_hat[0]) / float(closed.m_hat[0]) - 1.0)  # modulus0 / |mu*| - 1 = 2.2e-2 here
    # measured 3.8e-6 (the element's x_hat^2 correction and the table's error): 1.7e-4 of the gap; tol 1e-2 of it
    assert abs(float(small.m_hat[0]) / float(closed.m_hat[0]) - 1.0) < 1e-2 * gap


def test_dataset_metadata_names_the_drive(tmp_path):
    """metadata drive_amplitude sets the calibration's forward drive; absent it is the strain (what stzjax extract
    writes); an unknown value is an error that names the key and the file."""
    src = reconstructed_path()
    for value, expect in ((None, "strain"), ("stress", "stress")):
        d = tmp_path / f"ds_{value}"
        shutil.copytree(src, d)
        meta = json.loads((d / "metadata.json").read_text())
        meta.pop("drive_amplitude", None)
        if value is not None:
            meta["drive_amplitude"] = value
        (d / "metadata.json").write_text(json.dumps(meta))
        assert build_spec(load_dataset(d), "closed").forward.drive == expect
    meta["drive_amplitude"] = "force"
    (d / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="metadata.json.*drive_amplitude"):
        load_dataset(d)
