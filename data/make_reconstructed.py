"""Generate the shipped dataset stzjax/data/reconstructed/ from the paper's closed-form STZ model.

    python data/make_reconstructed.py [--out DIR] [--seed N]

These data are RECONSTRUCTED, NOT MEASURED: the paper prints no data values (MODEL.md section 7).
The settings (pressures, v0(p), alpha(p), f_hat grids, noise) are the defaults of
`stzjax.synthetic.generate_reconstructed`; every one is recorded in metadata.json's `generator`.
The folder is package data of stzjax.data (`stzjax.data.reconstructed_path()`), so it ships in the wheel.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import stzjax

stzjax.configure()  # float64, and equinox's NaN error mode before diffrax is imported (stzjax.runtime)
from stzjax.data import load_dataset, write_dataset
from stzjax.synthetic import DEFAULT_SEED, generate_reconstructed

HERE = pathlib.Path(__file__).resolve().parent
#: The package-data folder in this checkout (not reconstructed_path(), which may be an installed copy).
SHIPPED = HERE.parent / "stzjax" / "data" / "reconstructed"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=SHIPPED,
                    help="output folder (default: stzjax/data/reconstructed of this checkout)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED,
                    help=f"seed of numpy.random.default_rng for the noise (default {DEFAULT_SEED})")
    args = ap.parse_args(argv)

    ds = generate_reconstructed(seed=args.seed)
    write_dataset(args.out, ds)
    # The written folder must read back to exactly what was generated.
    if load_dataset(args.out) != ds:
        print(f"error: {args.out} does not read back to the generated dataset", file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {len(ds.conditions)} conditions, {len(ds.softening)} softening and "
          f"{len(ds.compaction)} compaction points (seed {args.seed})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
