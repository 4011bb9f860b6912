"""Dataset format: validation messages, exact round trips, the shipped reconstruction, conditions."""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math
import random

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import STZParams, closed_form, reconstructed_condition
from stzjax.data import DataError, Dataset, load_dataset, reconstructed_path, write_dataset
from stzjax.synthetic import generate_reconstructed, generate_synthetic, regenerate
from stzjax.params import RECON_PRESSURES_MPA

# A small valid dataset, as text, that each validation test breaks in one place.
TABLES = {
    "conditions.csv": [
        ["wave", "p_MPa", "v0_m_per_s", "f_drive_Hz"],
        ["S", "0.071", "151.6", ""],
        ["S", "0.141", "180", ""],
        ["P", "0.071", "257.8", "2000"],
        ["P", "0.141", "306", ""],
    ],
    "softening.csv": [
        ["wave", "p_MPa", "f_hat", "dmod_rel", "sigma"],
        ["S", "0.071", "1e-6", "-0.001", "0.002"],
        ["S", "0.071", "1e-5", "-0.03", "0.002"],
        ["S", "0.141", "1e-5", "-0.02", ""],
        ["P", "0.071", "1e-5", "-0.01", "0.002"],
        ["P", "0.141", "1e-5", "-0.01", "0.002"],
    ],
    "compaction.csv": [
        ["wave", "p_MPa", "f_hat", "dV_rel", "sigma"],
        ["S", "0.141", "1e-6", "-1e-7", "2e-6"],
        ["S", "0.141", "1e-5", "-1e-5", "2e-6"],
        ["P", "0.141", "1e-5", "-3e-6", "2e-6"],
    ],
}
META = {
    "L_mm": 18.5,
    "rho_kg_per_m3": 2400,
    "grain_diameter_mm": 0.7,
    "provenance": "test fixture",
    "synthetic": True,
    "generator": None,
}


def write_folder(folder, tables=None, meta=None):
    folder.mkdir(parents=True, exist_ok=True)
    for name, rows in (TABLES if tables is None else tables).items():
        if rows is None:
            continue
        with open(folder / name, "w", newline="") as fh:
            csv.writer(fh, lineterminator="\n").writerows(rows)
    (folder / "metadata.json").write_text(json.dumps(META if meta is None else meta))
    return folder


def with_cell(file, row, column, value):
    """Copy of TABLES with data row `row` (1-based) of `column` in `file` set to `value`."""
    t = copy.deepcopy(TABLES)
    header = t[file][0]
    t[file][row][header.index(column)] = value
    return t


def assert_names(err: DataError, file, column=None, row=None, *words):
    msg = str(err)
    assert file in msg, msg
    assert err.file.endswith(file)
    if column is not None:
        assert f"column '{column}'" in msg, msg
        assert err.column == column
    if row is not None:
        assert f"data row {row} (line {row + 1})" in msg, msg
        assert err.row == row
    for w in words:
        assert w in msg, msg


@pytest.fixture
def good(tmp_path):
    return write_folder(tmp_path / "good")


# ---------------------------------------------------------------------------------------------
# Loading a valid folder


def test_fixture_loads_sorted_in_si(good):
    ds = load_dataset(good)
    c = ds.conditions
    assert list(c.wave) == ["S", "S", "P", "P"]
    np.testing.assert_array_equal(c.p, [71000.0, 141000.0, 71000.0, 141000.0])
    np.testing.assert_array_equal(ds.pressures, [71000.0, 141000.0])
    np.testing.assert_array_equal(c.pressure_idx, [0, 1, 0, 1])
    assert ds.L == 0.0185 and ds.rho == 2400.0
    assert len(ds.softening) == 5 and len(ds.compaction) == 3
    s = ds.softening
    np.testing.assert_array_equal(s.cond_idx, [0, 0, 1, 2, 3])
    np.testing.assert_array_equal(s.p, c.p[s.cond_idx])
    assert math.isnan(s.sigma[2]) and s.sigma[0] == 0.002


def test_omega_fundamental_or_f_drive(good):
    ds = load_dataset(good)
    c = ds.conditions
    L = 18.5e-3
    # achieved 0 (below: 0 likewise): the same IEEE products and quotients, exact on any CPU; 1e-15 (~4 ulp) allows
    # another operation order
    assert c.omega[0] == pytest.approx(np.pi * 151.6 / L, rel=1e-15)
    assert c.omega[1] == pytest.approx(np.pi * 180.0 / L, rel=1e-15)
    assert c.omega[2] == pytest.approx(2 * np.pi * 2000.0, rel=1e-15)  # the P row with f_drive_Hz
    assert c.omega[3] == pytest.approx(np.pi * 306.0 / L, rel=1e-15)


def test_f_drive_column_may_be_absent(tmp_path):
    t = copy.deepcopy(TABLES)
    t["conditions.csv"] = [r[:3] for r in t["conditions.csv"]]
    ds = load_dataset(write_folder(tmp_path / "d", t))
    # achieved 0 (IEEE arithmetic); ~4 ulp
    np.testing.assert_allclose(ds.conditions.omega, np.pi * ds.conditions.v0 / 0.0185, rtol=1e-15)


def test_unsorted_rows_give_the_same_dataset(tmp_path):
    ref = load_dataset(reconstructed_path())
    shuffled = tmp_path / "shuffled"
    shuffled.mkdir()
    rng = random.Random(0)
    for name in ("conditions.csv", "softening.csv", "compaction.csv", "metadata.json"):
        lines = (reconstructed_path() / name).read_text().splitlines(keepends=True)
        if name.endswith(".csv"):
            body = lines[1:]
            rng.shuffle(body)
            lines = lines[:1] + body
        (shuffled / name).write_text("".join(lines))
    assert load_dataset(shuffled) == ref


def test_bom_whitespace_blank_lines_and_lower_case_wave(tmp_path, good):
    text = (good / "softening.csv").read_text().replace("S,", "s,").replace(",", " , ")
    (good / "softening.csv").write_text("\ufeff" + text + "\n\n")
    assert load_dataset(good).softening == load_dataset(write_folder(tmp_path / "ref")).softening


def test_unknown_column_warns(good):
    t = copy.deepcopy(TABLES)
    for i, r in enumerate(t["softening.csv"]):
        r.append("notes" if i == 0 else "x")
    write_folder(good, t)
    with pytest.warns(UserWarning, match="notes"):
        load_dataset(good)


def test_pressures_match_within_relative_1e9(good):
    ok = with_cell("softening.csv", 1, "p_MPa", "0.0710000000001")  # 1.4e-12 relative
    ds = load_dataset(write_folder(good, ok))
    assert ds.softening.p[0] == 71000.0
    bad = with_cell("softening.csv", 1, "p_MPa", "0.07101")
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(good, bad))
    assert_names(e.value, "softening.csv", "p_MPa", 1, "no condition (wave S, p_MPa 0.07101)")


def test_no_compaction_file(tmp_path):
    t = dict(TABLES, **{"compaction.csv": None})
    ds = load_dataset(write_folder(tmp_path / "d", t))
    assert len(ds.compaction) == 0 and ds.compaction.value.shape == (0,)


# ---------------------------------------------------------------------------------------------
# Validation: every error names file, column and row


CELL_ERRORS = [
    # file, data row, column, bad value, words in the message
    ("softening.csv", 2, "dmod_rel", "nan", ["NaN"]),
    ("softening.csv", 2, "dmod_rel", "", ["empty value"]),
    ("conditions.csv", 3, "v0_m_per_s", "", ["empty value"]),
    ("compaction.csv", 1, "f_hat", "abc", ["not a number"]),
    ("conditions.csv", 2, "p_MPa", "0", ["must be > 0"]),
    ("conditions.csv", 2, "p_MPa", "-0.141", ["must be > 0"]),
    ("softening.csv", 4, "p_MPa", "-0.071", ["must be > 0"]),
    ("softening.csv", 3, "f_hat", "-1e-5", ["f_hat must be > 0", "relative to f -> 0"]),
    ("softening.csv", 3, "f_hat", "0", ["f_hat must be > 0", "reference"]),
    ("compaction.csv", 2, "f_hat", "5", ["not a plausible"]),
    ("softening.csv", 5, "wave", "X", ["unknown wave 'X'"]),
    ("conditions.csv", 1, "wave", "SH", ["unknown wave 'SH'"]),
    ("conditions.csv", 4, "p_MPa", "141000", ["looks like Pa"]),
    ("softening.csv", 1, "p_MPa", "71000", ["looks like Pa"]),
    ("conditions.csv", 1, "v0_m_per_s", "0.18", ["outside 1..10000 m/s", "km/s"]),
    ("conditions.csv", 2, "v0_m_per_s", "180000", ["outside 1..10000 m/s", "mm/s"]),
    ("conditions.csv", 3, "f_drive_Hz", "-2000", ["must be > 0 Hz"]),
    ("softening.csv", 1, "sigma", "-0.002", ["sigma must be > 0"]),
    ("softening.csv", 1, "sigma", "0", ["sigma must be > 0"]),
    ("compaction.csv", 3, "sigma", "nan", ["NaN", "leave the cell empty"]),
    ("softening.csv", 2, "dmod_rel", "-20", ["in percent"]),
]


@pytest.mark.parametrize("file,row,column,value,words", CELL_ERRORS)
def test_bad_cell(tmp_path, file, row, column, value, words):
    t = with_cell(file, row, column, value)
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", t))
    assert_names(e.value, file, column, row, *words)


@pytest.mark.parametrize("file", ["softening.csv", "compaction.csv"])
def test_row_without_condition(tmp_path, file):
    t = copy.deepcopy(TABLES)
    t[file].append(["S", "0.283", "1e-5", "-0.01", ""])
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", t))
    row = len(t[file]) - 1
    assert_names(e.value, file, "p_MPa", row, "no condition (wave S, p_MPa 0.283)", "conditions.csv",
                 "0.071, 0.141")


@pytest.mark.parametrize("file", ["softening.csv", "compaction.csv"])
def test_duplicated_point(tmp_path, file):
    t = copy.deepcopy(TABLES)
    t[file].append(list(t[file][2]))
    t[file][-1][2] = "1.0e-5"  # same number, other spelling
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", t))
    assert_names(e.value, file, "f_hat", len(t[file]) - 1, "duplicated row", "same as data row 2")


def test_duplicated_condition(tmp_path):
    t = copy.deepcopy(TABLES)
    t["conditions.csv"].append(["S", "0.1410", "181", ""])
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", t))
    assert_names(e.value, "conditions.csv", "p_MPa", 5, "duplicated condition (wave S, p_MPa 0.1410)",
                 "same as data row 2")


@pytest.mark.parametrize("file,column", [("softening.csv", "f_hat"), ("conditions.csv", "v0_m_per_s"),
                                         ("compaction.csv", "dV_rel"), ("softening.csv", "wave")])
def test_missing_column(tmp_path, file, column):
    t = copy.deepcopy(TABLES)
    j = t[file][0].index(column)
    t[file] = [r[:j] + r[j + 1:] for r in t[file]]
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", t))
    assert_names(e.value, file, column, None, "missing column")


def test_wrong_field_count(tmp_path):
    t = copy.deepcopy(TABLES)
    t["softening.csv"][3] = t["softening.csv"][3][:3]
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", t))
    assert_names(e.value, "softening.csv", None, 3, "has 3 fields but the header has 5")


@pytest.mark.parametrize("file", ["conditions.csv", "softening.csv", "compaction.csv"])
@pytest.mark.parametrize("content,words", [("", "0 bytes"), ("header", "no data rows")])
def test_empty_file(good, file, content, words):
    text = "" if content == "" else ",".join(TABLES[file][0]) + "\n"
    (good / file).write_text(text)
    with pytest.raises(DataError) as e:
        load_dataset(good)
    assert_names(e.value, file, None, None, words)


@pytest.mark.parametrize("file", ["conditions.csv", "softening.csv", "metadata.json"])
def test_required_file_missing(good, file):
    (good / file).unlink()
    with pytest.raises(DataError) as e:
        load_dataset(good)
    assert_names(e.value, file, None, None, "required file is missing")


def test_not_a_folder(tmp_path):
    with pytest.raises(DataError, match="not a dataset folder"):
        load_dataset(tmp_path / "nope")


@pytest.mark.parametrize("key", ["L_mm", "rho_kg_per_m3", "grain_diameter_mm", "provenance",
                                 "synthetic", "generator"])
def test_metadata_missing_key(tmp_path, key):
    meta = {k: v for k, v in META.items() if k != key}
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", meta=meta))
    assert_names(e.value, "metadata.json", key, None, "missing key")


@pytest.mark.parametrize("key,value,words", [
    ("L_mm", 0.0185, "small values look like m"),
    ("L_mm", -1.0, "positive finite number"),
    ("L_mm", "18.5", "positive finite number"),
    ("rho_kg_per_m3", 2.4, "g/cm^3"),
    ("synthetic", "yes", "true or false"),
    ("generator", "closed form", "or null"),
    ("provenance", "  ", "non-empty string"),
])
def test_metadata_bad_value(tmp_path, key, value, words):
    meta = dict(META, **{key: value})
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", meta=meta))
    assert_names(e.value, "metadata.json", key, None, words)


def test_metadata_invalid_json(good):
    (good / "metadata.json").write_text('{"L_mm": 18.5,\n  "rho_kg_per_m3": }')
    with pytest.raises(DataError) as e:
        load_dataset(good)
    assert_names(e.value, "metadata.json", None, None, "not valid JSON (line 2")


def test_all_problems_of_a_file_are_listed(tmp_path):
    t = with_cell("softening.csv", 1, "f_hat", "-1")
    t["softening.csv"][4][0] = "Q"
    t["softening.csv"][5][4] = "-1"
    with pytest.raises(DataError) as e:
        load_dataset(write_folder(tmp_path / "d", t))
    msg = str(e.value)
    assert msg.startswith("3 problems")
    for needle in ("column 'f_hat', data row 1", "column 'wave', data row 4", "column 'sigma', data row 5"):
        assert needle in msg, msg
    assert len(e.value.problems) == 3 and e.value.row == 1


# ---------------------------------------------------------------------------------------------
# Writing: exact round trips


def test_round_trip_fixture(tmp_path, good):
    ds = load_dataset(good)
    write_dataset(tmp_path / "out", ds)
    back = load_dataset(tmp_path / "out")
    assert back == ds and back.path != ds.path
    # f_drive_Hz survives as written; rows without it stay empty (fundamental).
    with open(tmp_path / "out" / "conditions.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["f_drive_Hz"] for r in rows] == ["", "", "2000.0", ""]


def test_round_trip_shipped_is_byte_identical(tmp_path):
    ds = load_dataset(reconstructed_path())
    write_dataset(tmp_path / "out", ds)
    assert load_dataset(tmp_path / "out") == ds
    for name in ("conditions.csv", "softening.csv", "compaction.csv", "metadata.json"):
        assert (tmp_path / "out" / name).read_bytes() == (reconstructed_path() / name).read_bytes(), name


def test_round_trip_awkward_numbers(tmp_path):
    # Numbers whose naive Pa <-> MPa or Hz <-> rad/s conversion is not exact in binary.
    t = copy.deepcopy(TABLES)
    t["conditions.csv"][1][1:] = ["0.30000000000000004", "123.45678901234567", "1234.5678901234567"]
    t["conditions.csv"][3][3] = "0.1"
    for r in t["softening.csv"][1:3]:
        r[1] = "0.30000000000000004"
    ds = load_dataset(write_folder(tmp_path / "in", t))
    write_dataset(tmp_path / "out", ds)
    assert load_dataset(tmp_path / "out") == ds


def test_write_without_compaction_removes_stale_file(tmp_path, good):
    ds = load_dataset(good)
    empty = dataclasses.replace(ds, compaction=load_dataset(
        write_folder(tmp_path / "nc", dict(TABLES, **{"compaction.csv": None}))).compaction)
    write_dataset(good, empty)
    assert not (good / "compaction.csv").exists()
    assert load_dataset(good) == empty


def test_write_rejects_inconsistent_metadata(tmp_path, good):
    ds = load_dataset(good)
    with pytest.raises(ValueError, match="disagree with metadata"):
        write_dataset(tmp_path / "out", dataclasses.replace(ds, L=0.02))


# ---------------------------------------------------------------------------------------------
# The shipped reconstruction and the generator


def test_shipped_dataset_says_what_it_is():
    ds = load_dataset(reconstructed_path())
    assert ds.metadata["synthetic"] is True
    assert "NOT MEASURED" in ds.metadata["provenance"]
    g = ds.metadata["generator"]
    assert g["model"] == "closed form" and g["seed"] == 20221001
    assert g["params"] == {k: float(v) for k, v in dataclasses.asdict(STZParams()).items()}
    assert len(ds.conditions) == 12 and len(ds.softening) == 6 * 2 * 13 and len(ds.compaction) == 20
    # achieved 0 (the same product); 1e-15 ~4 ulp
    np.testing.assert_allclose(ds.pressures, np.array(RECON_PRESSURES_MPA) * 1e6, rtol=1e-15)
    assert set(ds.compaction.p) == {141000.0} and set(ds.compaction.wave) == {"S", "P"}
    np.testing.assert_array_equal(np.unique(ds.softening.sigma), [0.002])
    np.testing.assert_array_equal(np.unique(ds.compaction.sigma), [2e-6])
    f = np.unique(ds.softening.f_hat)
    assert len(f) == 13 and f[0] == 1e-6 and f[-1] == 1e-4
    # achieved 8.1e-15 (the stored f are geomspace to the last bit); tol 1e-13 (12x; was 1e-9)
    np.testing.assert_allclose(np.diff(np.log(f)), np.log(100) / 12, rtol=1e-13)
    fc = np.unique(ds.compaction.f_hat)
    assert len(fc) == 10 and fc[0] == 1e-6 and fc[-1] == 3e-5


def _same_data(a: Dataset, b: Dataset, rtol=1e-12):
    """Equal except the model values, which agree to rtol of each family's scale: the last bit of
    exp/tanh may differ between jax versions and CPUs. Achieved 0 on one machine (the same computation); rtol is
    the allowance for another jax version or CPU, not tightened (~1e4 ulp of the scale)."""
    assert a.conditions == b.conditions
    np.testing.assert_array_equal(a.pressures, b.pressures)
    for fam in ("softening", "compaction"):
        ca, cb = getattr(a, fam), getattr(b, fam)
        assert dataclasses.replace(ca, value=cb.value) == cb
        scale = np.max(np.abs(cb.value))
        np.testing.assert_allclose(ca.value, cb.value, rtol=0, atol=rtol * scale)


def test_regenerate_from_metadata_reproduces_shipped_files():
    shipped = load_dataset(reconstructed_path())
    again = regenerate(shipped.metadata)
    _same_data(again, shipped)
    versions = ("stzjax_version", "jax_version", "numpy_version")
    strip = lambda m: {**m, "generator": {k: v for k, v in m["generator"].items() if k not in versions}}  # noqa: E731
    assert strip(again.metadata) == strip(shipped.metadata)
    # ... and the default settings are the recorded ones.
    _same_data(generate_reconstructed(seed=shipped.metadata["generator"]["seed"]), shipped)


def test_noise_free_curves_are_the_closed_form():
    ds = generate_reconstructed(noise_soft=0.0, noise_comp=0.0)
    params = STZParams()
    for fam, fn in (("softening", closed_form.softening), ("compaction", closed_form.compaction)):
        c = getattr(ds, fam)
        assert np.all(np.isnan(c.sigma))  # no noise, no sigma
        for i in range(len(ds.conditions)):
            m = c.cond_idx == i
            if not m.any():
                continue
            cond = reconstructed_condition(str(ds.conditions.wave[i]), float(ds.conditions.p[i]))
            expect = np.asarray(fn(params, cond, jnp.asarray(c.f_hat[m])))
            # achieved 7.8e-15 (the generator evaluates the same closed form, batched); tol 1e-13 (13x; was 1e-12)
            np.testing.assert_allclose(c.value[m], expect, rtol=1e-13, atol=1e-18)


def test_generate_synthetic_other_parameters_and_alpha_values(tmp_path):
    params = STZParams(chi0=0.07, chi1_S=0.025, epsM=2.5e7)
    pressures = [0.5e6, 0.1e6]  # unsorted on purpose
    alpha = [3e4, 8e4]  # in the order of `pressures`
    ds = generate_synthetic(params, pressures, alpha, f_soft=[1e-5, 1e-6], f_comp=[2e-6, 2e-5],
                            comp_pressures_Pa=[0.1e6], noise_soft=0.0, noise_comp=0.0, waves=("S",))
    assert list(ds.conditions.wave) == ["S", "S"]
    np.testing.assert_array_equal(ds.pressures, [1e5, 5e5])
    cond = ds.make_conditions(np.array([8e4, 3e4]))
    assert ds.metadata["generator"]["alpha_per_s"] == [8e4, 3e4]
    pts = jax.tree_util.tree_map(lambda x: x[ds.softening.cond_idx], cond)
    # achieved 0 (the same evaluation); tol 1e-13 (floor; was 1e-12)
    np.testing.assert_allclose(ds.softening.value,
                               closed_form.softening(params, pts, ds.softening.f_hat), rtol=1e-13)
    write_dataset(tmp_path / "syn", ds)
    back = load_dataset(tmp_path / "syn")
    assert back == ds
    _same_data(regenerate(back.metadata), ds)


def test_seed_changes_noise_only():
    a = generate_reconstructed(seed=1)
    b = generate_reconstructed(seed=2)
    assert a.conditions == b.conditions and not np.array_equal(a.softening.value, b.softening.value)
    np.testing.assert_array_equal(a.softening.f_hat, b.softening.f_hat)


# ---------------------------------------------------------------------------------------------
# make_conditions


def test_make_conditions_alpha_per_row(good):
    ds = load_dataset(good)
    alpha = np.array([1.5e5, 1.0e5])
    cond = ds.make_conditions(alpha)
    np.testing.assert_array_equal(cond.alpha, [1.5e5, 1.0e5, 1.5e5, 1.0e5])  # S and P share alpha(p)
    np.testing.assert_array_equal(cond.is_p, [0, 0, 1, 1])
    np.testing.assert_array_equal(cond.p, ds.conditions.p)
    np.testing.assert_array_equal(cond.omega, ds.conditions.omega)
    np.testing.assert_allclose(cond.v0, ds.conditions.v0, rtol=1e-15)  # achieved 0 (IEEE arithmetic); ~4 ulp
    assert cond.alpha.shape == cond.rho.shape == cond.L.shape == (4,)
    np.testing.assert_array_equal(ds.make_conditions(2e4).alpha, np.full(4, 2e4))
    with pytest.raises(ValueError, match=r"expected \(2,\)"):
        ds.make_conditions(np.ones(3))


def test_make_conditions_under_jit_and_grad():
    ds = load_dataset(reconstructed_path())
    params = STZParams()
    s = ds.softening
    alpha0 = np.asarray([float(a) for a in ds.metadata["generator"]["alpha_per_s"]])

    def predict(alpha):
        cond = ds.make_conditions(alpha)
        pts = jax.tree_util.tree_map(lambda x: x[s.cond_idx], cond)
        return closed_form.softening(params, pts, s.f_hat)

    eager = predict(alpha0)
    jitted = jax.jit(predict)(jnp.asarray(alpha0))
    # achieved 4.5e-15 (XLA's fusion reorders operations); tol 1e-13 (22x; the floor)
    np.testing.assert_allclose(jitted, eager, rtol=1e-13)
    # The shipped values are this prediction plus noise of sd 0.002. Statistical (the shipped, seeded noise; the band
    # is what any seed passes for 156 points): achieved mean -0.03, sd 1.04
    resid = (s.value - np.asarray(eager)) / 0.002
    assert abs(resid.mean()) < 0.5 and 0.7 < resid.std() < 1.3
    g = jax.grad(lambda a: jnp.sum(predict(a) ** 2))(jnp.asarray(alpha0))
    assert g.shape == (6,) and bool(jnp.all(jnp.isfinite(g))) and bool(jnp.any(g != 0))


def test_generate_synthetic_from_a_forward_model_regenerates(tmp_path):
    """generate_synthetic(forward=...) makes the data with that Forward (here the nonlinear element's table), records
    it in the metadata, and regenerate rebuilds the same data from there; a fixed auto mask is refused."""
    from stzjax.forward import make_forward

    fwd = make_forward("nonlinear")
    kw = dict(pressures_Pa=[0.141e6, 0.566e6], f_soft=[1e-6, 3e-5, 1e-4], f_comp=[1e-5], comp_pressures_Pa=[0.141e6],
              seed=3)
    ds = generate_synthetic(forward=fwd, **kw)
    g = ds.metadata["generator"]
    assert g["forward"] == {"model": "nonlinear", "element": "table", "tol": None, "drive": "strain"} and \
        "softening_fn" not in g and ds.metadata["drive_amplitude"] == "strain"
    closed = generate_synthetic(**kw)
    # the element's softening departs from the closed form's at the largest drive (the data are the Forward's)
    assert not np.allclose(ds.softening.value, closed.softening.value, rtol=1e-3)
    write_dataset(tmp_path / "d", ds)
    back = load_dataset(tmp_path / "d")
    _same_data(regenerate(back.metadata), ds)
    with pytest.raises(ValueError, match="fixed mask"):
        generate_synthetic(forward=make_forward("auto", use_nonlinear=np.ones(3, bool)), **kw)
