"""Wall time of the main job (`make run` = `stzjax calibrate --out DIR`), cold and warm compilation cache.

    python benchmarks/main_job.py [--quick | --tiny] [--out benchmarks/results]

Each run is a fresh process, timed from its start to its exit (interpreter start-up, imports, compilation,
MAP, NUTS, report), with STZJAX_CACHE_DIR set to a new empty folder: "cold" is the first run (everything
compiled and written to the cache), "warm" the runs after it (compiled code read from the cache; numpyro
still traces its sampler in each process, which no disk cache saves). Target: warm <= 20 s. The rows of the
reports are checked to be identical between the runs (a seeded job). --quick: NUTS 2 x (100 + 100). --tiny (a
smoke run: still the real command, cold then warm, with the sampler as short as it goes): NUTS 1 x (20 + 20), 2
MAP restarts, one warm run, written to a new temporary folder unless --out is given. Writes main_job.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TARGET_WARM_S = 20.0


def timed_run(cmd, env) -> tuple[float, str]:
    t = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if out.returncode not in (0, 4, 5):  # 4 / 5: the job ran and its checks spoke; anything else is a failure
        raise SystemExit(f"error: {' '.join(cmd)} exited {out.returncode}:\n{out.stderr[-3000:]}")
    return wall, out.stdout


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="NUTS 2 x (100 + 100), one warm run")
    g.add_argument("--tiny", action="store_true", help="NUTS 1 x (20 + 20), 2 MAP restarts, one warm run (a smoke run)")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results; --tiny: a new temporary "
                    "folder)")
    ap.add_argument("--warm-runs", type=int, default=None,
                    help="warm runs after the cold one (default 2, quick and tiny 1)")
    a = ap.parse_args(argv)
    if a.out is None:  # a tiny run's numbers never land among the committed results
        a.out = (tempfile.mkdtemp(prefix="stzjax-bench-tiny-") if a.tiny
                 else str(Path(__file__).resolve().parent / "results"))
    n_warm = a.warm_runs if a.warm_runs is not None else (1 if a.quick or a.tiny else 2)
    if n_warm < 1:
        ap.error("--warm-runs must be >= 1 (the warm time is what is measured)")
    stzjax = str(Path(sys.executable).with_name("stzjax"))
    extra = (["--warmup", "100", "--samples", "100", "--chains", "2"] if a.quick else
             ["--warmup", "20", "--samples", "20", "--chains", "1", "--restarts", "2"] if a.tiny else [])
    with tempfile.TemporaryDirectory(prefix="stzjax-main-job-") as tmp:
        env = {**os.environ, "STZJAX_CACHE_DIR": str(Path(tmp) / "cache")}
        cmd = [stzjax, "-q", "calibrate", "--no-progress", "--out", str(Path(tmp) / "calibration"), *extra]
        runs, summaries = [], []
        for i in range(1 + n_warm):
            wall, _ = timed_run(cmd, env)
            summaries.append((Path(tmp) / "calibration" / "summary.csv").read_text())
            kind = "cold" if i == 0 else "warm"
            runs.append({"cache": kind, "wall_s": wall})
            print(f"{kind}: {wall:.1f} s", flush=True)
        cache_mb = sum(f.stat().st_size for f in (Path(tmp) / "cache").rglob("*") if f.is_file()) / 1e6
    warm = [r["wall_s"] for r in runs if r["cache"] == "warm"]
    doc = {"mode": "tiny" if a.tiny else "quick" if a.quick else "full", "machine": machine(),
           "command": " ".join(["stzjax", *cmd[1:]]), "runs": runs, "cold_s": runs[0]["wall_s"], "warm_s": min(warm),
           "cache_mb": cache_mb, "same_summary": all(s == summaries[0] for s in summaries),
           "target_warm_s": TARGET_WARM_S, "met": min(warm) <= TARGET_WARM_S}
    if not doc["same_summary"]:
        raise SystemExit("error: the seeded main job gave different summaries between runs")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "main_job.json").write_text(json.dumps(doc, indent=2))
    print(f"cold {doc['cold_s']:.1f} s, warm {doc['warm_s']:.1f} s (target <= {TARGET_WARM_S:g} s: "
          f"{'met' if doc['met'] else 'not met'}); cache {cache_mb:.0f} MB; wrote {out / 'main_job.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
