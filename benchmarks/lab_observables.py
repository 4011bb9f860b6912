"""What each observable is in the lab's terms, drawn from the model (issue 25 item 5): one figure, a panel each.

At the reconstruction's S wave, 0.141 MPa (the paper's values), for drives f_hat = the mode's strain amplitude:
  (a) the drive: the resonance curve of each level, as strain pi u / L against frequency (the single-mode resonator
      with the closed-form STZ modulus at every swept frequency, resonator.linear_amplitude); its peak strain is
      f_hat, which `stzjax extract` reads off a measured sweep;
  (b) the softening: (f_r(f) / f_r(f -> 0))^2 - 1 of the peaks (what a resonance measures, each level at its own
      resonance: forward.at_own_resonance), beside Eq. 8's mu(f)/mu(0) - 1 at the fixed fundamental, closed form and
      nonlinear table element;
  (c) Q^-1: the resonance's half-power width over its peak frequency (forward.resonance_q_inverse), beside the loss
      tangent tan delta at the drive frequency.
The results file holds the curves' numbers and the largest differences between the paired observables.

    python benchmarks/lab_observables.py      # -> results/lab_observables.json, results/lab_observables.png
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from _common import RESULTS, machine, pyplot, write

import jax.numpy as jnp
import numpy as np

from stzjax import resonator
from stzjax.forward import at_own_resonance, make_forward
from stzjax.params import STZParams, reconstructed_condition

WAVE, P_PA = "S", 0.141e6
SWEEP_F = (1e-6, 1e-5, 3e-5, 1e-4)
CURVE_F = np.geomspace(1e-7, 1e-4, 25)


def observables(params, cond, model):
    """The paired observables along CURVE_F for one model: fixed-w softening and tan delta, own-resonance softening
    and half-power width (each (n,))."""
    fwd = make_forward(model)
    f = jnp.asarray(CURVE_F)
    rows = resonator.with_omega(cond, jnp.full(f.shape, cond.omega))
    fixed = fwd(params, rows, f)
    own, q_width, w_r, ok = at_own_resonance(fwd, params, rows, f)
    _, _, w_r0, ok0 = at_own_resonance(fwd, params, rows, jnp.full(f.shape, 1e-10))
    return {"softening_fixed_w": np.asarray(fixed.softening).tolist(),
            "softening_resonance": np.asarray((w_r / w_r0) ** 2 - 1.0).tolist(),
            "tan_delta": np.asarray(fixed.q_inverse).tolist(), "q_inverse_width": np.asarray(q_width).tolist(),
            "ok": bool(np.all(np.asarray(ok & ok0)))}


def sweeps(params, cond):
    """The resonance curve of each SWEEP_F level: frequencies (Hz) and strain amplitudes pi u / L."""
    out = []
    for f in SWEEP_F:
        omegas = resonator.sweep_omegas(params, cond, n=200, lo=0.6, hi=1.1)
        u = resonator.linear_amplitude(params, cond, f, omegas)
        out.append({"f_hat": f, "freq_Hz": (np.asarray(omegas) / (2 * np.pi)).tolist(),
                    "strain": (np.asarray(u) * resonator.wavenumber(cond)).tolist()})
    return out


def plot(doc, path):
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    for s in doc["sweeps"]:
        ax[0].plot(np.asarray(s["freq_Hz"]) / 1e3, s["strain"], label=f"f_hat = {s['f_hat']:.0e}")
        ax[0].axhline(s["f_hat"], color="0.7", lw=0.6, ls=":")
    ax[0].set(xlabel="drive frequency (kHz)", ylabel="strain amplitude pi u / L", yscale="log",
              title="(a) drive: the peak strain is f_hat")
    ax[0].legend(fontsize=8)
    for model, style in (("closed", "-"), ("nonlinear", "--")):
        o = doc["models"][model]
        ax[1].plot(CURVE_F, -np.asarray(o["softening_resonance"]), style, color="C0",
                   label=f"(f_r / f_r0)^2 - 1, own resonance ({model})")
        ax[1].plot(CURVE_F, -np.asarray(o["softening_fixed_w"]), style, color="C1",
                   label=f"Eq. 8 at the fundamental ({model})")
        ax[2].plot(CURVE_F, o["q_inverse_width"], style, color="C0", label=f"half-power width / f_r ({model})")
        ax[2].plot(CURVE_F, o["tan_delta"], style, color="C1", label=f"tan delta at w ({model})")
    ax[1].set(xscale="log", yscale="log", xlabel="f_hat (strain amplitude)", ylabel="-softening",
              title="(b) softening")
    ax[2].set(xscale="log", xlabel="f_hat (strain amplitude)", ylabel="Q^-1", title="(c) dissipation")
    for a in ax[1:]:
        a.legend(fontsize=7)
    fig.suptitle(f"the observables as a resonance records them ({WAVE} wave, {P_PA / 1e6:g} MPa, the paper's values)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    params = STZParams()
    cond = reconstructed_condition(WAVE, P_PA)
    models = {m: observables(params, cond, m) for m in ("closed", "nonlinear")}
    diffs = {}
    for m, o in models.items():
        fixed, res = np.asarray(o["softening_fixed_w"]), np.asarray(o["softening_resonance"])
        tan, width = np.asarray(o["tan_delta"]), np.asarray(o["q_inverse_width"])
        diffs[m] = {"max_rel_softening_resonance_vs_fixed_w": float(np.max(np.abs(res / fixed - 1.0))),
                    "max_rel_width_vs_tan_delta": float(np.max(np.abs(width / tan - 1.0)))}
    doc = {"study": "lab_observables", "mode": "full", "machine": machine(), "wave": WAVE, "p_Pa": P_PA,
           "drive": "strain", "f_hat": CURVE_F.tolist(), "models": models, "sweeps": sweeps(params, cond),
           "differences": diffs, "total_s": time.perf_counter() - t0}
    a.out.mkdir(parents=True, exist_ok=True)
    plot(doc, a.out / "lab_observables.png")
    write(a.out, "lab_observables.json", doc, f" and {a.out / 'lab_observables.png'}")
    for m, d in diffs.items():
        print(f"{m}: resonance softening vs Eq. 8 at w: {d['max_rel_softening_resonance_vs_fixed_w']:.2%}; "
              f"width vs tan delta: {d['max_rel_width_vs_tan_delta']:.2%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
