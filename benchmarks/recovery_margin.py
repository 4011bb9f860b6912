"""How much room the recovery tests have. tests/test_calibration.py::test_recovery_covers_every_parameter (closed
form) and tests/test_calibration_element.py::test_nonlinear_recovery_covers_every_parameter (nonlinear element
through the table, data from direct element solves) assert every truth inside its 99 % HDI for one sampler seed.
Here the same data (data seed 11, resp. 12) are calibrated at the test's settings with sampler seeds 0 .. n-1. For
each parameter the script records where the truth falls in the pooled draws (its posterior quantile), whether it is
inside the 99 % HDI, and whether the test's whole check (tests/helpers.assert_recovers_every_parameter, the
diagnostics and, for the element, the table-against-direct-solve check) passes.

    python benchmarks/recovery_margin.py                     # closed, 20 sampler seeds -> results/recovery_margin.json
    python benchmarks/recovery_margin.py --model nonlinear   # -> results/recovery_margin_nonlinear.json
    python benchmarks/recovery_margin.py --tiny --out /tmp/w   # 2 seeds, short chains (a smoke run)
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--model", choices=("closed", "nonlinear"), default="closed")
    a = ap.parse_args(argv)
    import stzjax

    stzjax.configure()
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import CalibrationConfig, run_calibration
    from stzjax.calibration.build import build_spec
    from stzjax.calibration.diagnostics import hdi
    from stzjax.calibration.nuts import request_host_devices
    from stzjax.data import write_dataset
    from stzjax.synthetic import generate_synthetic

    request_host_devices(4)
    enable_compilation_cache()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    # the recovery tests' truth, data and check
    from helpers import (NONLINEAR_RECOVERY_RUN, RECOVERY_HDI, TRUTH_PARAMS, assert_recovers_every_parameter,
                         nonlinear_recovery_dataset, recovery_truth, truth_alpha)

    nonlinear = a.model == "nonlinear"
    data_seed = 12 if nonlinear else 11
    ds = nonlinear_recovery_dataset() if nonlinear else generate_synthetic(TRUTH_PARAMS, alpha_of_p=truth_alpha,
                                                                           seed=data_seed)
    truth = recovery_truth(ds.pressures, build_spec(ds, "closed").data.p_ref)
    seeds = list(range(2 if a.tiny else a.seeds))
    extra = dict(NONLINEAR_RECOVERY_RUN) if nonlinear else {}
    extra.update({"num_warmup": 100, "num_samples": 100} if a.tiny else {})
    cfg = CalibrationConfig().replace(**extra) if extra else CalibrationConfig()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(Path(tmp) / "data", ds)
        for s in seeds:
            res = run_calibration(Path(tmp) / "data", cfg, model=a.model, out_dir=Path(tmp) / f"cal{s}", seed=s,
                                  n_curve_draws=10, figures=False, verbose=False)
            row = {"seed": s, "max_rhat": float(res.diagnostics.max_rhat), "n_divergent": int(res.diagnostics.n_divergent),
                   "n_solver_failures": int(res.diagnostics.n_solver_failures),
                   "step_sizes": [h["step_size"] for h in res.nuts.health],
                   "depth1_shares": [h["depth1_share"] for h in res.nuts.health],
                   "frozen_chains": sum(h["frozen"] for h in res.nuts.health)}
            for k in ["chi0", "chi1_S", "chi1_P", "log10_p0", "log10_epsM", "log10_alpha_ref", "alpha_n"]:
                x = np.asarray(res.nuts.samples[k]).reshape(-1)
                lo, hi = hdi(x, RECOVERY_HDI)[0]
                row[k] = {"quantile": float(np.mean(x < truth[k])), "inside": bool(lo <= truth[k] <= hi)}
            for i, t in enumerate(truth["log10_alpha"]):
                x = np.asarray(res.nuts.samples["log10_alpha"]).reshape(-1, len(truth["log10_alpha"]))[:, i]
                lo, hi = hdi(x, RECOVERY_HDI)[0]
                row[f"log10_alpha[{i}]"] = {"quantile": float(np.mean(x < t)), "inside": bool(lo <= t <= hi)}
            try:
                verdicts = assert_recovers_every_parameter(res, truth)
                row["test_check"], row["alpha_verdicts"] = "pass", verdicts
            except AssertionError as err:
                row["test_check"], row["alpha_verdicts"] = f"fail: {err}", None
            if nonlinear:
                row["element_check"] = {k: res.element_check.get(k) for k in
                                        ("n_direct_failed", "max_softening_in_sd", "max_compaction_in_sd")}
            rows.append(row)
            # the parameters' entries (the element check and the alpha verdicts are dicts too)
            names = [k for k, v in row.items() if isinstance(v, dict) and "quantile" in v]
            print(s, {k: round(row[k]["quantile"], 3) for k in names}, flush=True)
    q = {k: [r[k]["quantile"] for r in rows] for k in names}
    summary = {k: {"quantile_min": min(v), "quantile_max": max(v), "inside_all_seeds": all(r[k]["inside"] for r in rows)}
               for k, v in q.items()}
    doc = {"study": "recovery_margin", "mode": "tiny" if a.tiny else "full", "hdi_prob": RECOVERY_HDI,
           "data_seed": data_seed, "sampler_seeds": seeds, "runs": rows, "summary": summary,
           "test_check_pass_share": float(np.mean([r["test_check"] == "pass" for r in rows])),
           "settings": {"model": a.model, "alpha_law": cfg.alpha_law, "nuts": {k: getattr(cfg.nuts, k) for k in
                        ("num_chains", "num_warmup", "num_samples", "target_accept_prob")}},
           "all_inside_share": float(np.mean([all(r[k]["inside"] for k in names) for r in rows])),
           "commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                    cwd=Path(__file__).parent).stdout.strip(),
           "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}"}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "recovery_margin.json" if a.model == "closed" else f"recovery_margin_{a.model}.json"
    (out / name).write_text(json.dumps(doc, indent=1))
    print(json.dumps(summary, indent=1), "\nall inside:", doc["all_inside_share"], "test check passes:",
          doc["test_check_pass_share"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
