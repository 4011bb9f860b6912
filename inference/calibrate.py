"""Posterior fit from a TOML config:  python inference/calibrate.py --config inference/reconstructed_closed.toml

Config keys (all optional): dataset (path; default the shipped data/reconstructed), model
(closed|nonlinear|auto), element (table|direct: how the nonlinear element is evaluated), alpha_law (free|power), out_dir, num_warmup, num_samples, num_chains, seed,
progress_bar, target_accept_prob, n_restarts, forward_mode_differentiation, and a [priors] table
with any field of stzjax.calibration.Priors.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

KEYS = {"dataset", "model", "element", "alpha_law", "out_dir", "num_warmup", "num_samples", "num_chains", "seed",
        "progress_bar", "target_accept_prob", "n_restarts", "forward_mode_differentiation", "priors"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help="TOML file")
    args = ap.parse_args(argv)
    cfg = tomllib.loads(Path(args.config).read_text())
    bad = sorted(set(cfg) - KEYS)
    if bad:
        raise SystemExit(f"{args.config}: unknown key(s) {bad}; allowed: {sorted(KEYS)}")
    from stzjax.calibration import run_calibration

    res = run_calibration(cfg.pop("dataset", None), out_dir=cfg.pop("out_dir", "results/calibration"), **cfg)
    print(f"report: {res.files.get('report')}")
    return 0 if res.diagnostics.ok else 2


if __name__ == "__main__":
    sys.exit(main())
