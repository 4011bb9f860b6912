"""Wall time of a full calibration (MAP + NUTS 4 x 1000 + report) on the shipped data.

    python benchmarks/bench_calibration.py [--nonlinear] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--nonlinear", action="store_true", help="also time model='nonlinear' (4 x 500)")
    ap.add_argument("--alpha-law", default="power", choices=("free", "power"))
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    from stzjax.calibration import run_calibration

    out = a.out or tempfile.mkdtemp(prefix="bench_calib_")
    t = time.perf_counter()
    r = run_calibration(None, "closed", out_dir=f"{out}/closed", alpha_law=a.alpha_law, verbose=False)
    wall = time.perf_counter() - t
    print(f"closed {a.alpha_law}: total {wall:.1f} s (" + ", ".join(f"{k} {v:.1f}" for k, v in r.timings.items())
          + f"); {r.diagnostics.text()}")
    if a.nonlinear:
        t = time.perf_counter()
        r = run_calibration(None, "nonlinear", out_dir=f"{out}/nonlinear", alpha_law=a.alpha_law, num_warmup=500,
                            num_samples=500, n_restarts=8, verbose=False)
        print(f"nonlinear {a.alpha_law}: total {time.perf_counter() - t:.1f} s ("
              + ", ".join(f"{k} {v:.1f}" for k, v in r.timings.items()) + f"); {r.diagnostics.text()}")


if __name__ == "__main__":
    main()
