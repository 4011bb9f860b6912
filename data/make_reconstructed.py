"""Generate the shipped dataset data/reconstructed/ from the paper's closed-form STZ model.

    python data/make_reconstructed.py [--out DIR] [--seed N]

These data are RECONSTRUCTED, NOT MEASURED: the paper prints no data values (MODEL.md section 7).
The settings (pressures, v0(p), alpha(p), f_hat grids, noise) are the defaults of
`stzjax.data.generate_reconstructed`; every one is recorded in metadata.json's `generator`.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from stzjax.data import DEFAULT_SEED, generate_reconstructed, load_dataset, write_dataset

HERE = pathlib.Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "reconstructed",
                    help="output folder (default: data/reconstructed next to this script)")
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
