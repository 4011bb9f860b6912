"""Every script runs (as numpyro's test_examples.py does): inference/calibrate.py with each shipped config, the
benchmark studies in tiny mode, the SBC sharded over two CPU devices and resumed after a kill, and the main job
stopped with Ctrl-C. Their own asserts run, and the files they write are read back and checked.

These are `make examples` (marker `examples`), not `make test`: each is a fresh process that compiles its own
programs. CI runs both."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.examples

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = sorted((ROOT / "inference").glob("*.toml"))
#: tiny sampler settings: the scripts' code paths and file formats, not their statistics
TINY = ["--set", "nuts.num_warmup=20", "--set", "num_samples=20", "--set", "num_chains=1", "--set", "n_restarts=2",
        "--set", "n_curve_draws=20"]


#: a hang guard, not a speed target: CI runs these with two other workers on two cores, where a run takes ~3x its
#: time alone (the shipped-sweeps run took 347 s there against a 400 s limit).
HANG_S = 1800


def _env() -> dict:
    """The suite's environment minus its XLA device count (conftest asks for one device per NUTS chain): each
    script makes its own request, as it does when a user runs it."""
    env = {**os.environ, "CI": "1"}
    env.pop("XLA_FLAGS", None)
    return env


def _run(args, timeout=None, **kw):
    timeout = HANG_S if timeout is None else timeout
    env = _env()
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=env, **kw)


@pytest.mark.parametrize("config", CONFIGS, ids=[c.stem for c in CONFIGS])
def test_calibrate_script_runs_each_shipped_config(config, tmp_path):
    import arviz as az
    import tomllib

    out = tmp_path / "cal"
    r = _run(["inference/calibrate.py", "--config", str(config), *TINY, "--set", f"out_dir='{out}'"])
    # `stzjax calibrate` without --strict: 0 although the diagnostics flag 20-draw chains (as they should)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"report: {out / 'report.md'}" in r.stdout
    cfg = tomllib.loads(config.read_text())
    idata = az.from_netcdf(out / "posterior.nc")
    assert idata.posterior.sizes["chain"] == 1 and idata.posterior.sizes["draw"] == 20
    assert {"chi0", "log10_alpha"} <= set(idata.posterior.data_vars)
    assert "y_soft" in idata.observed_data and "y_soft" in idata.log_likelihood
    checks = json.loads((out / "checks.json").read_text())
    assert checks["verdict"] and checks["curves"], checks.keys()
    report = (out / "report.md").read_text()
    assert cfg["model"] in report and "softening.png" in report
    assert (out / "softening.png").stat().st_size > 10_000
    assert not list(tmp_path.glob(".partial-*"))


def test_calibrate_script_set_errors_name_the_key(tmp_path):
    r = _run(["inference/calibrate.py", "--config", str(CONFIGS[0]), "--set", "num_warmpu=3"], timeout=120)
    assert r.returncode != 0 and "unknown key(s) ['num_warmpu']" in r.stderr and "Traceback" not in r.stderr


def _reps_done(path: Path) -> list[int]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines()[1:]:
        try:
            out.append(json.loads(line)["rep"])
        except json.JSONDecodeError:
            pass
    return out


def test_sbc_sharded_over_two_devices_resumes_after_a_kill(tmp_path):
    """The tiny SBC (8 replications, batches of 2, sharded over 2 CPU devices) is killed (SIGKILL) after its first
    batch is on disk; started again it does only the missing replications, and the summary holds each once."""
    args = [str(ROOT / "benchmarks" / "sbc.py"), "--tiny", "--reps", "8", "--devices", "2", "--out", str(tmp_path)]
    reps = tmp_path / "sbc_closed_reps.jsonl"
    p = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=_env())
    t0 = time.time()
    while not _reps_done(reps) and p.poll() is None and time.time() - t0 < 400:
        time.sleep(0.02)
    p.kill()
    first_out = p.communicate()[0]
    first = _reps_done(reps)
    assert p.returncode == -signal.SIGKILL, first_out[-2000:]
    # replications queued for the divergence remedy are written after their rerun, so the order may have gaps
    assert 1 <= len(first) < 8 and len(set(first)) == len(first), first
    r = _run(args)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert f"8 replications, {len(first)} already in" in r.stdout
    assert sorted(_reps_done(reps)) == list(range(8))  # nothing done twice, nothing lost
    doc = json.loads((tmp_path / "sbc_closed.json").read_text())
    assert doc["reps"] == 8 and doc["devices"] == 2 and len(doc["ranks"]) == 8
    # every replication records its code and devices (both processes, killed and resumed, ran this checkout)
    assert doc["replication_devices"] == ["2"] and len(doc["replication_commits"]) == 1, doc["replication_commits"]
    assert "None" not in doc["replication_commits"]
    assert all(0 <= k <= doc["settings"]["L"] for row in doc["ranks"] for k in row)
    assert set(doc["p_ecdf"]) == set(doc["columns"]) and len(doc["divergences_per_rep"]) == 8
    assert (tmp_path / "sbc_closed_ecdf.png").stat().st_size > 10_000
    # run_nuts's divergence remedy: a first run over DIVERGENT_SHARE was rerun at REMEDY_TARGET_ACCEPT, the rest not
    from stzjax.calibration.nuts import DIVERGENT_SHARE, REMEDY_TARGET_ACCEPT

    recs = [json.loads(x) for x in reps.read_text().splitlines()[1:]]
    n_draws = doc["settings"]["chains"] * doc["settings"]["samples"]
    for rec in recs:
        if "first_run" in rec:
            assert rec["first_run"]["divergences"] > DIVERGENT_SHARE * n_draws
            if rec.get("remedy_rerun_kept", True):
                assert rec["target_accept_prob"] == REMEDY_TARGET_ACCEPT
            else:  # the rerun was worse: the first run is kept, as run_nuts keeps it
                assert rec["target_accept_prob"] != REMEDY_TARGET_ACCEPT
                assert rec["rerun"]["divergences"] > rec["divergences"] or rec["rerun"]["n_frozen"] > rec["n_frozen"]
        else:
            assert rec["divergences"] <= DIVERGENT_SHARE * n_draws
    assert doc["reps_divergence_remedy"] == sum("first_run" in rec for rec in recs)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_main_job_stopped_with_ctrl_c_keeps_the_previous_results(tmp_path):
    """`stzjax calibrate` interrupted (SIGINT) while it samples: exit status 130 with a one-line message, no
    traceback, and the folder keeps the complete results of the run before (posterior.nc byte for byte)."""
    out = tmp_path / "cal"
    cli = [str(Path(sys.executable).parent / "stzjax"), "calibrate", "--warmup", "20", "--samples", "20",
           "--chains", "1", "--out", str(out)]
    first = subprocess.run(cli, cwd=ROOT, capture_output=True, text=True, timeout=HANG_S, env=_env())
    assert first.returncode in (0, 2), first.stderr[-2000:]
    before = {f.name: _digest(f) for f in out.iterdir()}
    assert "posterior.nc" in before and "report.md" in before
    # the interrupted run samples long (its draws are never kept): 20 draws end within a second or two of the MAP
    # table's line, and a loaded machine could deliver the signal after the run had finished
    long_run = [*cli[:cli.index("--samples") + 1], "5000", "--chains", "1", "--seed", "7", "--out", str(out)]
    p = subprocess.Popen(long_run, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    err = ""
    t0 = time.time()
    # the MAP table is logged before NUTS starts: interrupt the sampling
    while "chi0" not in err and p.poll() is None and time.time() - t0 < 300:
        err += p.stderr.readline()
    p.send_signal(signal.SIGINT)
    # a hang guard: Python handles the signal once control returns from native code, so a NUTS compilation in
    # flight finishes first (>120 s on a CI machine also running a benchmark: it timed out there at 120)
    rest_out, rest_err = p.communicate(timeout=600)
    err += rest_err
    assert p.returncode == 130, err[-2000:]
    assert "interrupted: the output folder keeps its previous files" in err and "Traceback" not in err
    assert {f.name: _digest(f) for f in out.iterdir()} == before
    assert not list(tmp_path.glob(".partial-*"))


#: what `stzjax bench --tiny` must leave in its folder: each study's results file, read back below
BENCH_FILES = ("speed.json", "integrators.json", "steady_vs_transient.json", "gradients.json", "work_precision.json",
               "fidelity.json", "calibration.json", "main_job.json", "chi_dynamics.json")


def test_stzjax_bench_tiny_runs_every_study_and_renders_their_tables(tmp_path):
    import render  # benchmarks/render.py: every block must render from the tiny results

    committed = [*(ROOT / p for p in render.PAGES), *sorted((ROOT / "benchmarks" / "results").glob("*.json"))]
    before = {f: _digest(f) for f in committed}
    cli = str(Path(sys.executable).parent / "stzjax")
    r = subprocess.run([cli, "bench", "--tiny", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                       timeout=HANG_S, env=_env())
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for name in BENCH_FILES:
        doc = json.loads((tmp_path / name).read_text())
        assert isinstance(doc, dict) and doc, name
    blocks = render.render(tmp_path)
    assert set(blocks) == set(render.BLOCKS) and all(b.strip() for b in blocks.values())
    # the pages and the committed results are untouched by a tiny run
    assert {f: _digest(f) for f in committed} == before


@pytest.mark.parametrize("script", ["bench_element.py", "drive_convention.py", "fit_check_false_alarm.py",
                                    "identifiability.py", "table_series.py", "strain_table_axes.py", "sweep_bias.py",
                                    "verdict_power.py"])
def test_benchmark_scripts_outside_stzjax_bench_run_tiny(script, tmp_path):
    args = [str(ROOT / "benchmarks" / script), "--tiny"]
    if script != "bench_element.py":
        args += ["--out", str(tmp_path)]
    r = _run(args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    if script == "identifiability.py":
        doc = json.loads((tmp_path / "identifiability.json").read_text())
        assert doc["mode"] == "tiny" and doc["runs"]["dissipation"]["n_dissipation"] > 0
        # the sweep runs: the extraction's Q^-1 sd grows with the amplitude noise (3 % against 0.3 %: ~10x), and the
        # modelled rising loss has a posterior of its own
        sd = [doc["runs"][f"sweeps_noise_{n}%"]["extracted_qinv_sigma_median"] for n in ("0.3", "1", "3")]
        assert sd[0] < sd[1] < sd[2] and 5 < sd[2] / sd[0] < 20, sd
        assert doc["runs"]["rising_loss_modelled"]["qinv_rise"]["median"] > 0
        assert "qinv_rise" not in doc["runs"]["rising_loss_unmodelled"]
        assert (tmp_path / "identifiability.png").stat().st_size > 10_000
    if script == "strain_table_axes.py":  # every node solved; kappa -> 0 meets the stress table
        doc = json.loads((tmp_path / "strain_table_axes.json").read_text())
        # tiny: 9 kappa nodes, achieved 2.0e-4 at its 3 points (the full run's 17 nodes: 2.4e-5 at 9 points)
        assert all(r["all_ok"] for r in doc["points"]) and doc["max_kappa0_minus_stress_table"] < 1e-3, doc
    if script == "sweep_bias.py":  # the fits converge and their pulls are O(1)
        doc = json.loads((tmp_path / "sweep_bias.json").read_text())
        assert doc["all_converged"] and doc["over_seeds"]["max_abs_pull_f_r"]["max"] < 6.0, doc["over_seeds"]
    if script == "table_series.py":  # the two contractions of the table agree to rounding
        doc = json.loads((tmp_path / "table_series_tiny.json").read_text())
        assert doc["max_rel_value_diff"] < 1e-12 and doc["max_grad_diff_over_max_grad"] < 1e-12, doc
    if script == "drive_convention.py":  # the root is the closer of the two to the strain-controlled element
        doc = json.loads((tmp_path / "drive_convention.json").read_text())
        for k in ("reconstruction", "recovery_set", "recovery_set_alpha_x1000"):
            r = doc[k]
            # every point compared: the strain-controlled reference solved at each (in the stiff set on its
            # deviation form), and the root inside the table
            assert r["stress_root"]["n_compared"] == r["n_points"] == 12
            assert r["stress_root"]["max_softening_diff_in_sd"] < r["stress_today"]["max_softening_diff_in_sd"]
    if script == "verdict_power.py":  # both families ran; the element's misfit is measured, not assumed
        doc = json.loads((tmp_path / "verdict_power_tiny.json").read_text())
        dist, el = doc["summary"]["distortion"]["sizes"], doc["summary"]["element"]["sizes"]
        assert dist[0]["misfit_sd"] == 3.0 and el[0]["misfit_sd"] > 0 and all(r["n"] == 1 for r in dist + el)
        assert doc["machine"]["commit"] and doc["commits"]
    if script == "fit_check_false_alarm.py":
        docs = list(tmp_path.glob("fit_check_false_alarm_*.json"))
        doc = json.loads(docs[0].read_text())
        lo, hi = doc["pass_rate_ci95"]
        assert lo <= doc["pass_rate"] <= hi and doc["n_reps"] == 2 and doc["machine"]["commit"]
        assert all(r["commit"] for r in doc["replications"])
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from fit_check_false_alarm import clopper_pearson

        # the figures: 1 failure in 30 has a 95 % lower bound of 83 %, 1 in 20 of 75 %
        assert np.allclose(clopper_pearson(29, 30), (0.8278, 0.9992), atol=1e-4)
        assert abs(clopper_pearson(19, 20)[0] - 0.7513) < 1e-4 and clopper_pearson(20, 20)[1] == 1.0


def test_materials_tiny_closed_form_misfits_element_data_and_still_mixes(tmp_path):
    """The cheapest member of the materials set (benchmarks/materials.py --tiny: material 0, far from the paper's values,
    made by direct element solves), calibrated with the closed form at the defaults: its verdict says the model misfits
    (the element is needed at these drives), and its chains still move (no frozen chain, R-hat <= 1.01)."""
    r = _run([str(ROOT / "benchmarks" / "materials.py"), "--tiny", "--out", str(tmp_path)])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads((tmp_path / "materials_tiny.json").read_text())
    (run,) = doc["runs"]
    assert run["model"] == "closed" and not run["fit_passes"], run["fit_verdict"]
    assert run["max_rhat"] <= 1.01 and not run["chains_dropped"] and run["n_retries"] == 0, run
    assert min(run["step_sizes"]) > 1e-3 * max(run["step_sizes"]), run["step_sizes"]


def test_shipped_sweeps_extract_then_calibrate(tmp_path):
    """The sweep workflow from the command line: stzjax extract on the shipped synthetic sweeps, and the one-command
    path stzjax calibrate --sweeps (tiny sampler), which extracts the same dataset beside its report: the report has
    the dissipation curves and a baseline per condition."""
    import arviz as az

    from stzjax.data import sweeps_path

    cli = str(Path(sys.executable).parent / "stzjax")
    ds = tmp_path / "extracted"
    r = subprocess.run([cli, "extract", str(sweeps_path()), "--out", str(ds)], cwd=ROOT, capture_output=True, text=True,
                       timeout=HANG_S, env=_env())
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert len(list((ds / "figures").glob("sweep_*.png"))) == 54
    out = tmp_path / "cal"
    r = subprocess.run([cli, "calibrate", "--sweeps", str(sweeps_path()), "--alpha-law", "free", "--warmup", "20",
                        "--samples", "20", "--chains", "1", "--restarts", "2", "--no-progress", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=HANG_S, env=_env())
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for name in ("softening.csv", "dissipation.csv", "conditions.csv"):
        assert (out / "dataset" / name).read_text() == (ds / name).read_text()
    idata = az.from_netcdf(out / "posterior.nc")
    assert idata.posterior["log10_Qinv0"].shape[-1] == 6 and "y_diss" in idata.log_likelihood
    assert (out / "dissipation.png").is_file() and "dissipation (Q^-1) points" in (out / "report.md").read_text()


def test_library_table_builds_run_as_documented(tmp_path):
    """`python -m stzjax.fidelity` in a fresh process (nothing has switched on float64 there): the tiny grid's table
    is written, every element solve succeeded and it carries the fingerprint of this code (was: PrecisionError,
    the module's main never called stzjax.configure)."""
    out = tmp_path / "fidelity_table.json"
    r = _run(["-m", "stzjax.fidelity", "--tiny", "--out", str(out)])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    tab = json.loads(out.read_text())
    from stzjax import fidelity
    from stzjax.fidelity import BUILD_GRIDS

    n_nodes, n_p, n_f = BUILD_GRIDS["tiny"]
    assert tab["n_points"] == 2 * n_nodes * n_p * n_f and tab["n_failed"] == 0
    assert len(tab["g_softening"]) == n_nodes and all(g > 0 for g in tab["g_softening"])
    assert tab["fingerprint"] == fidelity.fidelity_fingerprint()
    # the element table's entry point, at degrees 2 x 2 x 2 (~1 min; the shipped table's take minutes)
    out = tmp_path / "element_table.npz"
    r = _run(["-m", "stzjax.element_table", "--degrees", "2", "2", "2", "--check", "2", "--out", str(out)])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    from stzjax import element_table

    assert element_table.load_element_table(out).coeffs.shape == (3, 2, 2, 2)
    assert element_table.table_info(out)["fingerprint"] == element_table.element_fingerprint()
