"""Wall time of `stzjax calibrate` at its defaults on a ~250-point dataset with dissipation, warm compilation cache.

The dataset is a member of the materials set (benchmarks/materials.py: direct element solves, far from the paper's
values) with dissipation. Each model is calibrated twice in one process run after run: the first run fills the
persistent compilation cache, the second is the one timed (what a user's second run of the same data costs), each
stage as run_calibration times it. Targets (issue 23 item 6): nonlinear (table) <= 90 s, closed form <= 20 s.

    python benchmarks/wall_time.py               # -> results/wall_time.json
    python benchmarks/wall_time.py --tiny --out /tmp/w   # closed form only, one run (a smoke run)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--material", type=int, default=1, help="index in the materials set (default 1: with dissipation)")
    ap.add_argument("--seed", type=int, default=None, help="the materials set's seed (default: its own)")
    ap.add_argument("--models", default="closed,nonlinear")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--tiny", action="store_true")
    a = ap.parse_args(argv)
    import stzjax

    stzjax.configure()  # float64 and equinox's NaN error mode first (stzjax.runtime)
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import run_calibration
    from stzjax.calibration.nuts import request_host_devices
    from stzjax.data import write_dataset
    from stzjax.files import write_atomic

    request_host_devices(4)
    enable_compilation_cache()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import materials

    a.seed = materials.DEFAULT_SEED if a.seed is None else a.seed

    m = materials.draw_materials(a.material + 1, a.seed)[a.material]
    out = Path(a.out)
    made = RESULTS / "materials_data" / f"material_{a.material}"
    if a.seed == materials.DEFAULT_SEED and (made / "metadata.json").is_file():
        data_dir = made  # the materials set's own file of this material (same seed: the same direct solves)
    else:
        data_dir = out / "wall_time_data"
        write_dataset(data_dir, materials.make_dataset(m, a.seed + 100 * m["index"]))
    runs = []
    models = ["closed"] if a.tiny else a.models.split(",")
    for model in models:
        for attempt in (("timed",) if a.tiny else ("warm-up", "timed")):
            t0 = time.perf_counter()
            res = run_calibration(data_dir, model=model, figures=False, verbose=False)
            wall = time.perf_counter() - t0
            d = res.spec.data
            runs.append({"model": model, "run": attempt, "wall_s": wall, "timings": res.timings,
                         "points": int(d.n_soft + d.n_comp + d.n_diss), "max_rhat": float(res.diagnostics.max_rhat),
                         "min_ess_bulk": float(res.summary["ess_bulk"].min()),
                         "min_ess_tail": float(res.summary["ess_tail"].min()), "n_divergent": res.nuts.n_divergent,
                         "n_retries": res.nuts.n_retries, "n_extensions": res.nuts.n_extensions,
                         "nuts_notes": res.nuts.notes, "fit_passes": bool(res.fit.ok)})
            print(f"{model} {attempt}: {wall:.1f} s ({', '.join(f'{k} {v:.1f}' for k, v in res.timings.items())})",
                  flush=True)
    doc = {"study": "wall_time", "mode": "tiny" if a.tiny else "full", "material": m, "dataset": str(data_dir),
           "runs": runs, "commit": materials._commit(),
           "targets_s": {"closed": 20.0, "nonlinear": 90.0},
           "machine": {"machine": platform.machine(), "platform": platform.platform(), "python": sys.version.split()[0],
                       "cpu_count": os.cpu_count()}}
    write_atomic(out / ("wall_time_tiny.json" if a.tiny else "wall_time.json"),
                 lambda t: t.write_text(json.dumps(doc, indent=1)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
