"""Long runs lose nothing: result files are replaced whole or not at all (stzjax.files), the SBC's
per-replication file survives a kill, and its rank-uniformity test has the size it claims.

The end-to-end kills (a calibration stopped with SIGINT, an SBC killed with SIGKILL and resumed) are in
tests/test_scripts.py (`make examples`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stzjax.files import PARTIAL_PREFIX, staged_folder, write_atomic, write_text_atomic

ROOT = Path(__file__).resolve().parent.parent

import sbc


def test_interrupted_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "posterior.nc"
    write_text_atomic(target, "complete old result")

    def half_then_ctrl_c(tmp):
        tmp.write_text("trunc")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, half_then_ctrl_c)
    assert target.read_text() == "complete old result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["posterior.nc"]


def test_staged_folder_moves_all_files_in_or_none(tmp_path):
    out = tmp_path / "calibration"
    with staged_folder(out) as stage:
        (stage / "posterior.nc").write_text("new 1")
        (stage / "report.md").write_text("new 1")
    assert (out / "posterior.nc").read_text() == "new 1" and (out / "report.md").read_text() == "new 1"
    with pytest.raises(KeyboardInterrupt):
        with staged_folder(out) as stage:
            (stage / "posterior.nc").write_text("new 2")
            raise KeyboardInterrupt  # killed before report.md was written
    # the folder is the complete first set, not a mix of the two runs
    assert (out / "posterior.nc").read_text() == "new 1" and (out / "report.md").read_text() == "new 1"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(PARTIAL_PREFIX)]


def test_sbc_replication_file_drops_a_line_cut_by_a_kill_and_checks_settings(tmp_path):
    path = tmp_path / "sbc_closed_reps.jsonl"
    settings = {"model": "closed", "seed": 0}
    good = [json.dumps({"settings": settings}), json.dumps({"rep": 0, "ranks": [1]}), json.dumps({"rep": 1, "ranks": [2]})]
    path.write_text("\n".join(good) + "\n" + '{"rep": 2, "ran')  # killed while writing replication 2
    done = sbc.read_replications(path, settings)
    assert sorted(done) == [0, 1]
    assert path.read_text() == "\n".join(good) + "\n"  # cut back to whole lines, so appends stay valid JSONL
    with pytest.raises(SystemExit, match="sbc_closed_reps.jsonl holds replications made with other settings"):
        sbc.read_replications(path, {"model": "closed", "seed": 1})


def test_ecdf_band_has_its_nominal_size_and_catches_overconfidence():
    """Uniform ranks leave the simultaneous 95 % band in ~5 % of sets; ranks of an overconfident posterior
    (the truth too often in the tails: a U shape) leave it almost always."""
    n, L = 100, 19
    band = sbc.ecdf_band(n, L, n_sim=4000, seed=1)
    rng = np.random.default_rng(2)
    p_uniform = np.array([sbc.ecdf_pvalue(rng.integers(0, L + 1, n), L, band) for _ in range(400)])
    size = float(np.mean(p_uniform < 0.05))
    # 400 sets: the binomial sd of a 5 % rate is 1.1 %; measured 5.75 % with these seeds
    assert 0.02 <= size <= 0.09, size
    # the plotted band: the whole ECDF of a uniform set lies inside it in ~95 % of sets (measured 94.25 %)
    inside = []
    for _ in range(400):
        _, f = sbc.ecdf_points(rng.integers(0, L + 1, n), L)
        inside.append(np.all((f >= band["lower"]) & (f <= band["upper"])))
    assert 0.91 <= np.mean(inside) <= 0.98
    u_shaped = np.concatenate([rng.integers(0, 3, n // 2), rng.integers(L - 2, L + 1, n - n // 2)])
    assert sbc.ecdf_pvalue(u_shaped, L, band) < 0.001
    biased = np.minimum(rng.integers(0, L + 1, n), rng.integers(0, L + 1, n))  # truth systematically low
    assert sbc.ecdf_pvalue(biased, L, band) < 0.01
    # the chi-square test of the same uniform sets has its size too (a second, coarser opinion)
    p_chi = np.array([sbc.chisquare_pvalue(rng.integers(0, L + 1, n), L, 5) for _ in range(200)])
    assert np.mean(p_chi < 0.05) <= 0.12  # measured 2.5 %


def test_split_rhat_flags_chains_that_disagree():
    rng = np.random.default_rng(0)
    mixed = rng.normal(size=(4, 500))
    apart = mixed + np.array([0.0, 0.0, 1.0, 1.0])[:, None]
    assert abs(sbc.split_rhat(mixed) - 1.0) < 0.01
    assert sbc.split_rhat(apart) > 1.1
