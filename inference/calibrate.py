"""Posterior fit from a TOML config:  python inference/calibrate.py --config inference/reconstructed_closed.toml

The same as `stzjax calibrate --config FILE` (this script forwards its arguments to it): a config holds any field
of stzjax.calibration.CalibrationConfig (model, element, alpha_law, dataset, out_dir, seed, ...), a [map] and a
[nuts] table (MapConfig, NutsConfig) and a [priors] table (calibration.Priors); unknown keys are an error naming
the file. `--set KEY=VALUE` (repeatable, VALUE in TOML syntax, nuts.FIELD for a field of the [nuts] table)
overrides one field, e.g. a short smoke run:

    python inference/calibrate.py --config inference/reconstructed_closed.toml --set nuts.num_warmup=50 \
        --set nuts.num_samples=50 --set out_dir='"/tmp/smoke"'

Every other flag of `stzjax calibrate` works too (--strict for an exit code that says whether the checks passed).
"""

from __future__ import annotations

import sys

from stzjax.cli import main

if __name__ == "__main__":
    sys.exit(main(["calibrate", *sys.argv[1:]]))
