"""Posterior fit from a TOML config:  python inference/calibrate.py --config inference/reconstructed_closed.toml

A config holds any field of stzjax.calibration.CalibrationConfig (model, element, alpha_law, dataset,
out_dir, num_warmup, num_samples, num_chains, seed, target_accept_prob, n_restarts, progress, ...) and a
[priors] table with any field of stzjax.calibration.Priors; unknown keys are an error naming the file.
The same file works with `stzjax calibrate --config FILE`.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help="TOML file")
    args = ap.parse_args(argv)
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import CalibrationConfig, run_calibration
    from stzjax.calibration.nuts import request_host_devices
    from stzjax.cli import configure_logging

    try:
        cfg = CalibrationConfig.from_toml(args.config)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    configure_logging()
    enable_compilation_cache()
    request_host_devices(cfg.num_chains)  # a chain per CPU device (calibration.nuts), before jax starts
    res = run_calibration(cfg.dataset, cfg, out_dir=cfg.out_dir or "results/calibration")
    print(f"report: {res.files.get('report')}")
    return 0 if res.diagnostics.ok else 2


if __name__ == "__main__":
    sys.exit(main())
