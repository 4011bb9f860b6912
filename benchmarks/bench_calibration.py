"""Wall time of a full calibration (MAP + NUTS 4 x (1000 warmup + 1000 draws) + report) on the shipped data.

    python benchmarks/bench_calibration.py [--alpha-law power|free] [--nonlinear] [--nl-warmup N --nl-samples N]
                                            [--skip-closed] [--json results/bench/calibration.json]

Prints the total and its breakdown (setup, MAP incl. compilation, NUTS incl. compilation, postprocess,
report) and the convergence diagnostics; --json also writes them. The issue's target for the closed form
is <= 60 s total on the project's 2-core CPU (a fresh process: compile times included).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def _row(name, r, wall):
    d = r.diagnostics
    return {"run": name, "total_s": wall, **{k: float(v) for k, v in r.timings.items()},
            "n_divergent": d.n_divergent, "max_rhat": d.max_rhat, "min_ess_bulk": d.min_ess_bulk,
            "min_ess_tail": d.min_ess_tail, "ok": d.ok,
            "mean_leapfrog_steps": float(r.nuts.extra["num_steps"].mean()),
            "num_warmup": int(r.nuts.mcmc.num_warmup), "num_samples": int(r.nuts.mcmc.num_samples),
            "num_chains": int(r.nuts.mcmc.num_chains)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--nonlinear", action="store_true", help="also time model='nonlinear'")
    ap.add_argument("--skip-closed", action="store_true")
    ap.add_argument("--alpha-law", default="power", choices=("free", "power"))
    ap.add_argument("--nl-warmup", type=int, default=1000)
    ap.add_argument("--nl-samples", type=int, default=1000)
    ap.add_argument("--nl-chains", type=int, default=4)
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from stzjax.calibration import run_calibration

    out = a.out or tempfile.mkdtemp(prefix="bench_calib_")
    rows = []
    if not a.skip_closed:
        t = time.perf_counter()
        r = run_calibration(None, "closed", out_dir=f"{out}/closed", alpha_law=a.alpha_law, verbose=False)
        wall = time.perf_counter() - t
        rows.append(_row(f"closed {a.alpha_law}", r, wall))
        print(f"closed {a.alpha_law}: total {wall:.1f} s (" + ", ".join(f"{k} {v:.1f}" for k, v in r.timings.items())
              + f"); mean leapfrog steps {rows[-1]['mean_leapfrog_steps']:.1f}; {r.diagnostics.text()}", flush=True)
    if a.nonlinear:
        t = time.perf_counter()
        r = run_calibration(None, "nonlinear", out_dir=f"{out}/nonlinear", alpha_law=a.alpha_law,
                            num_warmup=a.nl_warmup, num_samples=a.nl_samples, num_chains=a.nl_chains, n_restarts=8,
                            verbose=False)
        wall = time.perf_counter() - t
        rows.append(_row(f"nonlinear {a.alpha_law}", r, wall))
        print(f"nonlinear {a.alpha_law} ({a.nl_chains} x {a.nl_warmup}+{a.nl_samples}): total {wall:.1f} s ("
              + ", ".join(f"{k} {v:.1f}" for k, v in r.timings.items()) + f"); {r.diagnostics.text()}", flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
