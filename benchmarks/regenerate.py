"""Every study the documentation quotes, regenerated at this commit: `make bench`.

    python benchmarks/regenerate.py                # the whole plan, current results skipped (hours to days)
    python benchmarks/regenerate.py --plan         # print the plan and its estimated time; run nothing
    python benchmarks/regenerate.py --only sbc.py materials.py

The plan (PLAN) names each study's command and the results entries it writes. It prints the estimated total time
first: each study's wall time recorded in its current results (per replication times the planned count where the
study resumes), "unknown" where none is recorded. A study whose entries are current (benchmarks/check_results.py:
made at a descendant of the last change to its code) is skipped, so a killed regeneration started again goes on
where it stopped; the studies that resume by themselves (their replication logs) are always called, and any
replications made at older code are moved aside first (*.stale), so that a result never mixes commits. Every study
runs as its own process, writing into benchmarks/results/; then render.py rewrites the pages' tables, and
check_results.py reports what is still not current. Refuses to run with uncommitted source changes (a result is
never made at +dirty code).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
import check_results  # noqa: E402

RESULTS = BENCH / "results"


@dataclasses.dataclass(frozen=True)
class Study:
    script: str
    args: tuple = ()
    entries: tuple = ()  # the results entries (check_results names) it writes
    logs: tuple = ()  # replication logs it resumes from (a resumable study)
    planned: int | None = None  # replications or runs planned (the estimate scales the per-unit time)

    @property
    def command(self) -> list[str]:
        if self.script == "stzjax":  # the installed CLI, beside this interpreter
            return [str(Path(sys.executable).parent / "stzjax"), *self.args]
        return [sys.executable, str(BENCH / self.script), *self.args]


_PRODUCTION = ("--chains", "4", "--warmup", "1000", "--samples", "1000")
#: In order: the fast studies first, the long replication studies last.
PLAN = (
    Study("speed.py", entries=("speed",)),
    Study("work_precision.py", entries=("work_precision", "integrators", "steady_vs_transient", "gradients")),
    Study("fidelity_map.py", entries=("fidelity",)),
    Study("bench_calibration.py", ("--nonlinear",), entries=("calibration",)),
    Study("main_job.py", entries=("main_job",)),
    Study("chi_dynamics.py", entries=("chi_dynamics",)),
    Study("drive_convention.py", entries=("drive_convention",)),
    Study("lab_observables.py", entries=("lab_observables",)),
    Study("baseline_coordinate.py", entries=("baseline_coordinate",)),
    Study("strain_table_axes.py", entries=("strain_table_axes",)),
    Study("strain_table_axes.py", ("--coordinates", "nominal"), entries=("strain_table_axes_nominal",)),
    Study("table_series.py", entries=("table_series",)),
    Study("sweep_bias.py", entries=("sweep_bias",)),
    Study("sweep_workflow.py", entries=("sweep_workflow",)),
    Study("identifiability.py", entries=("identifiability",)),
    Study("wall_time.py", entries=("wall_time",)),
    Study("statistical_margins.py", entries=("statistical_margins",)),
    Study("recovery_margin.py", entries=("recovery_margin",)),
    Study("recovery_margin.py", ("--model", "nonlinear"), entries=("recovery_margin_nonlinear",)),
    Study("map_coverage.py", entries=("map_coverage_11",)),
    Study("map_coverage.py", ("--baseline-prior", "half_normal", "--copies", "10"),
          entries=("map_coverage_11_half_normal",)),
    Study("map_coverage.py", ("--noise-scale", "0", "--copies", "1"), entries=("map_coverage_11_noise0",)),
    Study("map_coverage.py", ("--noise-scale", "0", "--copies", "1", "--baseline-prior", "half_normal"),
          entries=("map_coverage_11_noise0_half_normal",)),
    Study("map_coverage.py", ("--noise-scale", "0", "--copies", "1", "--baseline-prior", "flat_in_Q"),
          entries=("map_coverage_11_noise0_flat_in_Q",)),
    Study("map_coverage.py", ("--noise-scale", "0", "--copies", "1", "--baseline-prior", "flat_in_logQ"),
          entries=("map_coverage_11_noise0_flat_in_logQ",)),
    Study("fit_check_false_alarm.py", ("--model", "closed", "--reps", "100", "--resume"),
          entries=("fit_check_false_alarm_closed",), logs=("fit_check_false_alarm_closed.json",), planned=100),
    Study("fit_check_false_alarm.py", ("--model", "nonlinear", "--reps", "100", "--resume"),
          entries=("fit_check_false_alarm_nonlinear",), logs=("fit_check_false_alarm_nonlinear.json",), planned=100),
    Study("fit_check_false_alarm.py", ("--model", "auto", "--reps", "100", "--resume"),
          entries=("fit_check_false_alarm_auto",), logs=("fit_check_false_alarm_auto.json",), planned=100),
    Study("verdict_power.py", entries=("verdict_power",), logs=("verdict_power_runs.jsonl",), planned=240),
    Study("compare_false_preference.py", entries=("compare_false_preference",),
          logs=("compare_false_preference_runs.jsonl",), planned=20),
    Study("materials.py", entries=("materials",), logs=("materials_runs.jsonl",)),
    Study("sweep_coverage.py", ("--n", "20"), entries=("sweep_coverage",),
          logs=("sweep_coverage_runs_w0.jsonl", "sweep_coverage_runs_w1.jsonl"), planned=20),
    Study("sbc.py", ("--model", "closed", "--reps", "500", "--devices", "2"), entries=("sbc_closed",),
          logs=("sbc_closed_reps.jsonl",), planned=500),
    Study("sbc.py", ("--model", "nonlinear", "--reps", "100", "--devices", "2"), entries=("sbc_nonlinear",),
          logs=("sbc_nonlinear_reps.jsonl",), planned=100),
    Study("sbc.py", ("--model", "closed", "--prior", "default", "--reps", "200", "--chains", "4", "--warmup", "300",
                     "--samples", "300", "--batch", "4"), entries=("sbc_closed_default",),
          logs=("sbc_closed_default_reps.jsonl",), planned=200),
    Study("sbc.py", ("--model", "closed", "--prior", "default", "--reps", "200", "--chains", "4", "--warmup", "300",
                     "--samples", "300", "--production-check", "8"), entries=("sbc_closed_default_production_check",)),
    Study("sbc.py", ("--model", "closed", "--prior", "default", "--reps", "300", *_PRODUCTION, "--batch", "4"),
          entries=("sbc_closed_default_production",), logs=("sbc_closed_default_production_reps.jsonl",),
          planned=300),
    Study("sbc.py", ("--model", "nonlinear", "--prior", "default", "--reps", "100", *_PRODUCTION, "--batch", "4"),
          entries=("sbc_nonlinear_default_production",), logs=("sbc_nonlinear_default_production_reps.jsonl",),
          planned=100),
    Study("stzjax", ("compare", "--out", "benchmarks/results/compare"), entries=("compare",)),
)
#: Committed results this plan keeps as they are: dated side-by-side timings of a remedy (docs/performance.md, "Only
#: runs side by side compare"), each made at the commits it compares; a rerun today would not be that comparison.
NOT_REGENERATED = ("wall_time_52460dd_rerun", "wall_time_870bd37", "wall_time_9a4dc9b", "wall_time_e3a19a5")
#: Seconds per unit where a log records it (a batch of replications, a run).
_UNIT_TIME = ("batch_s", "wall_s", "seconds")


def _records(study: Study) -> list[dict]:
    out = []
    for name in study.logs:
        p = RESULTS / name
        if not p.is_file():
            continue
        if p.suffix == ".jsonl":
            out += [json.loads(line) for line in p.read_text().splitlines() if line.strip()]
        else:
            out += json.loads(p.read_text()).get("replications", [])
    return out


def estimate_s(study: Study) -> float | None:
    """The study's expected wall time (s) from its recorded results, None if they record none."""
    recs = _records(study)
    if recs and study.planned:
        per = [next((r[k] for k in _UNIT_TIME if isinstance(r.get(k), (int, float))), None) for r in recs]
        per = [x for x in per if x is not None]
        # a batch row holds several replications
        n_units = sum(len(r.get("reps", [None])) if isinstance(r.get("reps"), list) else 1 for r in recs)
        if per and n_units:
            return sum(per) / n_units * study.planned
    if recs:  # a log without a planned count: the whole previous run
        per = [next((r[k] for k in _UNIT_TIME if isinstance(r.get(k), (int, float))), 0.0) for r in recs]
        if sum(per) > 0:
            return sum(per)
    total = 0.0
    for entry in study.entries:
        p = RESULTS / f"{entry}.json"
        if not p.is_file():
            return None
        t = _recorded_s(json.loads(p.read_text()))
        if t is None:
            return None
        total += t
    return total


def _recorded_s(doc) -> float | None:
    """A results file's wall time: its total_s or wall_s, else the sum over its list of runs' own times."""
    if not isinstance(doc, dict):
        return None
    t = next((doc[k] for k in ("total_s", "wall_s") if isinstance(doc.get(k), (int, float))), None)
    if t is not None:
        return float(t)
    for v in doc.values():
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            per = [next((x[k] for k in ("total_s", "wall_s", "seconds") if isinstance(x.get(k), (int, float))), None)
                   for x in v]
            if all(x is not None for x in per):
                return float(sum(per))
    return None


def _text(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def status(rows: dict, study: Study) -> str:
    """'current', 'stale' (some entry not current) or 'missing' (an entry absent)."""
    got = [rows.get(e) for e in study.entries]
    if any(r is None for r in got):
        return "missing"
    return "current" if all(r["ok"] or r["problems"] == ["orphan: no page, script or notebook refers to it"]
                            for r in got) else "stale"


def set_aside_stale(study: Study) -> list[str]:
    """Move a resumable study's logs made at older code aside (name.stale), so it starts over at this commit: a log
    stays where every replication's commit is a descendant of the last change to the study's code (check_results'
    rule), so that commits touching other files do not restart it."""
    last = check_results.last_code_change(study.script)
    moved = []
    for name in study.logs:
        p = RESULTS / name
        if not p.is_file():
            continue
        recs = _records(dataclasses.replace(study, logs=(name,)))
        commits = {r.get("commit", "") for r in recs}
        current = all(c and not c.endswith("+dirty") and check_results.made_after(last, c) for c in commits)
        if not current:
            p.rename(p.with_name(p.name + ".stale"))
            moved.append(name)
    return moved


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plan", action="store_true", help="print the plan and its estimated time; run nothing")
    ap.add_argument("--only", nargs="+", metavar="SCRIPT", help="only the studies of these scripts")
    a = ap.parse_args(argv)
    plan = [s for s in PLAN if not a.only or s.script in a.only]
    unknown = set(a.only or ()) - {s.script for s in PLAN}
    if unknown:
        raise SystemExit(f"error: --only: no study of {sorted(unknown)} in the plan")
    rows = {r["entry"]: r for r in check_results.check()}
    total, n_unknown = 0.0, 0
    print("study | status | estimated")
    for s in plan:
        st = status(rows, s)
        est = estimate_s(s)
        todo = st != "current" or s.logs
        if todo:
            total += est or 0.0
            n_unknown += est is None
        print(f"{s.script} {' '.join(s.args)} | {st}{' (resumes)' if s.logs else ''} | "
              f"{_text(est) if todo else 'skipped'}")
    print(f"estimated total: {_text(total)}" + (f" plus {n_unknown} studies with no recorded time" if n_unknown else ""),
          flush=True)
    if a.plan:
        return 0
    from _common import commit

    if commit().endswith("+dirty"):
        raise SystemExit("error: uncommitted source changes: commit first (a result is never made at +dirty code)")
    failed = []
    for s in plan:
        if status(rows, s) == "current" and not s.logs:
            continue
        moved = set_aside_stale(s) if s.logs else []
        if moved:
            print(f"== set aside (made at older code): {', '.join(moved)}", flush=True)
        print(f"== {' '.join(s.command[1:])}", flush=True)
        t = time.perf_counter()
        r = subprocess.run(s.command, cwd=BENCH.parent)
        print(f"== {s.script}: exit {r.returncode} after {_text(time.perf_counter() - t)}", flush=True)
        if r.returncode != 0:
            failed.append(f"{s.script} {' '.join(s.args)} (exit {r.returncode})")
    subprocess.run([sys.executable, str(BENCH / "render.py"), "--write"], cwd=BENCH.parent)
    left = [r for r in check_results.check() if not r["ok"]]
    print(f"not current after the run: {', '.join(r['entry'] for r in left) or 'none'}")
    if failed:
        print("failed: " + "; ".join(failed))
    return 1 if failed or left else 0


if __name__ == "__main__":
    raise SystemExit(main())
