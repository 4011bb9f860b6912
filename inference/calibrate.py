"""Posterior fit from a TOML config:  python inference/calibrate.py --config inference/reconstructed_closed.toml

A config holds any field of stzjax.calibration.CalibrationConfig (model, element, alpha_law, dataset,
out_dir, num_warmup, num_samples, num_chains, seed, target_accept_prob, n_restarts, progress, ...) and a
[priors] table with any field of stzjax.calibration.Priors; unknown keys are an error naming the file.
The same file works with `stzjax calibrate --config FILE`. `--set KEY=VALUE` (repeatable, VALUE in TOML syntax)
overrides one field, e.g. a short smoke run:

    python inference/calibrate.py --config inference/reconstructed_closed.toml --set num_warmup=50 \
        --set num_samples=50 --set out_dir='"/tmp/smoke"'
"""

from __future__ import annotations

import argparse
import sys
import tomllib


def parse_override(text: str) -> tuple[str, object]:
    """'KEY=VALUE' with VALUE in TOML syntax (a bare word that is not TOML is taken as a string)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise SystemExit(f"error: --set {text!r}: expected KEY=VALUE")
    try:
        return key.strip(), tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key.strip(), value


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help="TOML file")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config field (TOML value syntax); repeatable")
    args = ap.parse_args(argv)
    from stzjax.cache import enable_compilation_cache
    from stzjax.calibration import CalibrationConfig, run_calibration
    from stzjax.calibration.nuts import request_host_devices
    from stzjax.cli import configure_logging

    try:
        cfg = CalibrationConfig.from_toml(args.config)
        if args.set:
            doc = tomllib.loads(open(args.config, encoding="utf-8").read())
            doc.update(parse_override(t) for t in args.set)
            cfg = CalibrationConfig.from_dict(doc, where=f"{args.config} with --set {' '.join(args.set)}")
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    configure_logging()
    enable_compilation_cache()
    request_host_devices(cfg.num_chains)  # a chain per CPU device (calibration.nuts), before jax starts
    try:
        res = run_calibration(cfg.dataset, cfg, out_dir=cfg.out_dir or "results/calibration")
    except KeyboardInterrupt:
        print("interrupted: the output folder keeps its previous files (nothing was half written)", file=sys.stderr)
        return 130
    print(f"report: {res.files.get('report')}")
    return 0 if res.diagnostics.ok else 2


if __name__ == "__main__":
    sys.exit(main())
