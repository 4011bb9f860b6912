"""Generate the shipped synthetic resonance sweeps stzjax/data/sweeps_synthetic/ (the input of `stzjax extract`).

    python data/make_sweeps.py [--out DIR]

These sweeps are SYNTHETIC, NOT MEASURED: `stzjax.synthetic.generate_dispersive_sweeps` with its defaults (numpy code
apart from the fitting code and the likelihoods: the single-mode resonator with the closed-form STZ modulus evaluated
at every swept frequency, at the paper's parameters and the reconstruction's laws, S and P at 0.071, 0.141 and 0.566
MPa, nine drive levels f_hat = 1e-6 .. 1e-4 rising as in Fig. 1(b), 41 frequencies each, a baseline loss
Q0^-1 = 5e-3 inside the modulus and 1 % amplitude noise); every setting and every sweep's noise-free peak and width
are recorded in metadata.json's `generator`. (Until issue 26 they came from generate_sweeps, whose modulus is held at
the reference resonance along and across the sweeps: the very line shape stzjax.extract fits.)
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

import stzjax

stzjax.configure()  # float64, and equinox's NaN error mode before diffrax is imported (stzjax.runtime)
from stzjax.data import load_sweeps, write_sweeps
from stzjax.synthetic import generate_dispersive_sweeps

HERE = pathlib.Path(__file__).resolve().parent
SHIPPED = HERE.parent / "stzjax" / "data" / "sweeps_synthetic"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=SHIPPED,
                    help="output folder (default: stzjax/data/sweeps_synthetic of this checkout)")
    args = ap.parse_args(argv)
    sw = generate_dispersive_sweeps()
    write_sweeps(args.out, sw)
    back = load_sweeps(args.out)
    if not all(np.array_equal(getattr(back, k), getattr(sw, k)) for k in ("amplitude", "f_hz", "drive_level", "sigma")):
        print(f"error: {args.out} does not read back to the generated sweeps", file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {sw.n_sweeps} sweeps, {len(sw.f_hz)} rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
