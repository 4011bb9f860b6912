"""The two-step route's per-sweep bias on sweeps it did not make (issue 26 item 2), over noise seeds.

stzjax.synthetic.generate_dispersive_sweeps (numpy, apart from the fitting code: the resonator with the STZ modulus
at every swept frequency, a baseline loss inside the modulus, 1 % amplitude noise) makes the shipped sweeps' design
(S and P at 0.071, 0.141, 0.566 MPa, nine drive levels) at each seed; stzjax.extract.fit_sweeps fits them with its
resonator line shape (a modulus constant along the sweep). Per seed: the pulls (fit - truth) / fit sd of the peak
frequency f_r and of Q^-1 against the generator's noise-free peak and half-power width over it, their mean, spread
and largest |value|, the largest relative error of Q^-1, and whether every fit converged; then their spread over
seeds. tests/test_dispersive_sweeps.py checks one seed against bounds set from this file.

    python benchmarks/sweep_bias.py                       # seeds 0-19 -> results/sweep_bias.json
    python benchmarks/sweep_bias.py --tiny --out /tmp/w   # 3 seeds
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _common import RESULTS, machine, write

import numpy as np

from stzjax.extract import fit_sweeps
from stzjax.synthetic import generate_dispersive_sweeps

STATS = ("mean_pull_f_r", "sd_pull_f_r", "max_abs_pull_f_r", "mean_pull_q_inverse", "sd_pull_q_inverse",
         "max_abs_pull_q_inverse", "max_rel_error_q_inverse")


def one_seed(seed: int) -> dict:
    sw = generate_dispersive_sweeps(seed=seed)
    fits = fit_sweeps(sw)
    truths = sw.metadata["generator"]["sweeps"]
    f_true = np.array([t["f_r_Hz"] for t in truths])
    q_true = np.array([t["q_inverse_width"] for t in truths])
    pf = (fits.f_r - f_true) / fits.sd_f_r
    pq = (fits.q_inverse - q_true) / fits.sd_q_inverse
    vals = (pf.mean(), pf.std(), np.abs(pf).max(), pq.mean(), pq.std(), np.abs(pq).max(),
            np.max(np.abs(fits.q_inverse / q_true - 1)))
    return {"seed": seed, "n_sweeps": int(sw.n_sweeps), "all_converged": bool(np.all(fits.converged)),
            **{k: float(v) for k, v in zip(STATS, vals)}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--tiny", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = [one_seed(s) for s in range(3 if a.tiny else a.seeds)]
    over = {k: {"mean": float(np.mean([r[k] for r in rows])), "sd": float(np.std([r[k] for r in rows])),
                "min": float(np.min([r[k] for r in rows])), "max": float(np.max([r[k] for r in rows]))} for k in STATS}
    doc = {"study": "sweep_bias", "mode": "tiny" if a.tiny else "full", "machine": machine(),
           "generator": "stzjax.synthetic.generate_dispersive_sweeps (defaults but the seed)",
           "fit": "stzjax.extract.fit_sweeps, line shape 'resonator'", "seeds": rows, "over_seeds": over,
           "all_converged": all(r["all_converged"] for r in rows), "total_s": time.perf_counter() - t0}
    Path(a.out).mkdir(parents=True, exist_ok=True)
    write(a.out, "sweep_bias.json", doc)
    for k, v in over.items():
        print(f"{k:26s} mean {v['mean']:+.3f}  sd {v['sd']:.3f}  range {v['min']:+.3f} .. {v['max']:+.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
