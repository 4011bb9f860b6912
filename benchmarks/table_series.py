"""The element table's series at grouped points, per point against grouped by condition, side by side in one run.

`element_table.logratios` contracts the table's Chebyshev series once per condition along alpha/w when the points'
group vector is known at trace time (the calibration's), and in full at every point otherwise. This times one
log-density value-and-gradient of `--model nonlinear` (4 chains vectorized at prior draws) on a dataset both ways,
interleaved, and checks the two agree.

    python benchmarks/table_series.py                 # material 1 of the materials set -> results/table_series.json
    python benchmarks/table_series.py --tiny --out /tmp/t   # the shipped dataset, few repeats (a smoke run)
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
    ap.add_argument("--dataset", default=None, help="dataset folder (default: material 1 of the materials set)")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--tiny", action="store_true")
    a = ap.parse_args(argv)
    import stzjax

    stzjax.configure()
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.flatten_util import ravel_pytree
    from numpyro.infer import Predictive
    from numpyro.infer.util import unconstrain_fn

    from stzjax import element_table as et
    from stzjax.calibration import CalibrationConfig, build_spec
    from stzjax.calibration.fit import energies
    from stzjax.calibration.spec import latent_sites
    from stzjax.data import load_dataset, reconstructed_path
    from stzjax.files import write_atomic

    if a.dataset is None:
        a.dataset = str(reconstructed_path() if a.tiny else RESULTS / "materials_data" / "material_1")
    repeats = 5 if a.tiny else a.repeats
    spec = build_spec(load_dataset(a.dataset), CalibrationConfig(model="nonlinear"))
    closed = spec.closed()
    draws = Predictive(closed.model, num_samples=4, return_sites=latent_sites(closed))(jax.random.PRNGKey(0),
                                                                                         **closed.observed)
    us = [unconstrain_fn(spec.model, (), spec.observed, {k: v[i] for k, v in draws.items()}) for i in range(4)]
    flat = jnp.stack([ravel_pytree(u)[0] for u in us])
    unravel = ravel_pytree(us[0])[1]
    both = energies(spec)

    def potential(x):
        e = both(unravel(x))
        return e[0] - e[1]

    grouped_segments = et._segments
    per_point = {"per_point": lambda *args: None, "grouped": grouped_segments}
    fns, first, out = {}, {}, {}
    for name, seg in per_point.items():
        et._segments = seg  # read at trace time: each jitted function keeps the path it was traced with
        fns[name] = jax.jit(jax.vmap(jax.value_and_grad(potential)))
        t = time.perf_counter()
        out[name] = jax.block_until_ready(fns[name](flat))
        first[name] = time.perf_counter() - t
    et._segments = grouped_segments
    times = {name: [] for name in fns}
    for _ in range(repeats):  # interleaved: the machine's drift hits both alike
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn(flat))
            times[name].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    v0, g0 = (np.asarray(x) for x in out["per_point"])
    v1, g1 = (np.asarray(x) for x in out["grouped"])
    doc = {"study": "table_series", "mode": "tiny" if a.tiny else "full", "dataset": str(a.dataset),
           "points": int(spec.data.n_soft + spec.data.n_comp + spec.data.n_diss), "chains": 4, "repeats": repeats,
           "median_s": med, "first_call_s": first, "per_point_over_grouped": med["per_point"] / med["grouped"],
           "max_rel_value_diff": float(np.max(np.abs(v1 - v0) / np.abs(v0))),
           "max_grad_diff_over_max_grad": float(np.max(np.abs(g1 - g0)) / np.max(np.abs(g0))),
           "machine": {"machine": platform.machine(), "platform": platform.platform(), "python": sys.version.split()[0],
                       "cpu_count": os.cpu_count(), "commit": _commit()}}
    print(json.dumps({k: doc[k] for k in ("points", "median_s", "per_point_over_grouped", "max_rel_value_diff",
                                          "max_grad_diff_over_max_grad")}, indent=1))
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_atomic(out_dir / ("table_series_tiny.json" if a.tiny else "table_series.json"),
                 lambda p: p.write_text(json.dumps(doc, indent=1)))
    return 0


def _commit() -> str:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import commit

    return commit()


if __name__ == "__main__":
    raise SystemExit(main())
