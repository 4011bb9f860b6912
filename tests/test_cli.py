"""The command line: predict output equals the library; bad arguments fail with clear messages."""

import json

import numpy as np
import pytest

from stzjax import cli, closed_form as cf
from stzjax.params import STZParams, reconstructed_condition


def run_cli(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_predict_json_equals_closed_form(capsys):
    code, out, _ = run_cli(capsys, "predict", "--wave", "P", "--p-MPa", "0.566", "--f", "1e-6", "3e-5",
                           "--param", "chi0=0.07", "--json")
    assert code == 0
    doc = json.loads(out)
    params = STZParams(chi0=0.07)
    cond = reconstructed_condition("P", 0.566e6)
    f = np.array([1e-6, 3e-5])
    np.testing.assert_allclose(doc["softening"], cf.softening(params, cond, f), rtol=1e-14)
    np.testing.assert_allclose(doc["compaction"], cf.compaction(params, cond, f), rtol=1e-14)
    np.testing.assert_allclose(doc["m_hat"], cf.m_hat_linear(params, cond, f), rtol=1e-14)
    assert doc["params"]["chi0"] == 0.07 and doc["condition"]["wave"] == "P"
    assert doc["condition"]["omega_rad_per_s"] == pytest.approx(np.pi * doc["condition"]["v0_m_per_s"] / 0.0185)


def test_predict_table_lists_every_f(capsys):
    code, out, _ = run_cli(capsys, "predict", "--wave", "S", "--p-MPa", "0.141", "--f", "1e-6", "1e-5", "1e-4")
    assert code == 0
    rows = [ln for ln in out.splitlines() if ln and not ln.startswith("#") and "f_hat" not in ln]
    assert len(rows) == 3 and float(rows[2].split()[0]) == pytest.approx(1e-4)


@pytest.mark.parametrize("argv, message", [
    (["--p-MPa", "141000"], "looks like Pa"),
    (["--p-MPa", "-1"], "must be > 0"),
    (["--p-MPa", "0.1", "--alpha", "-5"], "alpha must be > 0"),
    (["--p-MPa", "0.1", "--param", "chi9=1"], "NAME one of"),
    (["--p-MPa", "0.1", "--param", "chi0=abc"], "not a number"),
])
def test_predict_rejects_bad_arguments(capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        cli.main(["predict", "--wave", "S", "--f", "1e-5", *argv])
    assert message in str(exc.value)


def test_predict_rejects_negative_f():
    with pytest.raises(SystemExit, match="--f values"):
        cli.main(["predict", "--wave", "S", "--p-MPa", "0.1", "--f=-1e-5"])
