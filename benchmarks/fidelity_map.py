"""Fidelity map: the closed form's error against the nonlinear element, and the rule's table.

    python benchmarks/fidelity_map.py [--quick | --tiny] [--write-table] [--out benchmarks/results]

1. Table: stzjax.fidelity.build_fidelity_table (the library's build, also `python -m stzjax.fidelity`): at
   log-spaced alpha/w nodes, the maxima over S and P, p in [0.05, 3] MPa and x_hat <= 1 of
   G_s = err_softening / (kappa x_hat^2) and G_m = |m_n/m_l - 1| / x_hat^2, timed here.
   --write-table stores them in stzjax/fidelity_table.json (what choose_model uses).
2. Heat maps (PNG): closed-form error over f in [1e-7, 1e-4] and p in [0.05, 3] MPa at the
   reconstruction's alpha(p), for softening, m_hat and compaction, with the noise level of the
   shipped data (0.002 softening, 2e-6 compaction) drawn as a contour, and the rule's boundary.
Everything measured is written to fidelity.json. --tiny: a smoke run of both parts (3 nodes, one pressure, 6 x 3
maps, so that table and maps are one batch shape, one compile); its table is never written to the package.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax.numpy as jnp
import numpy as np

from _common import add_mode_args, mode_of, out_dir, tiny_cache
from stzjax import fidelity
from stzjax.artefacts import write_json_table
from stzjax.params import STZParams, reconstructed_alpha

NOISE = {"softening": 2e-3, "compaction": 2e-6}


batch_conditions = fidelity.reconstruction_conditions
_errors = fidelity.batched_errors()

#: heat maps (f, p) per mode; tiny: 6 x 3 = 18 points, the batch shape of the tiny table (fidelity.BUILD_GRIDS:
#: 2 x 1 x 3 x 3), so that _errors compiles once
MAP_GRIDS = {"full": (31, 21), "quick": (12, 6), "tiny": (6, 3)}


def heat_maps(params, mode, out_dir):
    from stzjax.scenes._style import plt, save

    n_f, n_p = MAP_GRIDS[mode]
    f = np.geomspace(1e-7, 1e-4, n_f)
    p = np.geomspace(0.05e6, 3e6, n_p)
    result = {}
    for wave in ("S", "P"):
        F, Pm = np.meshgrid(f, p)
        c = batch_conditions(np.full(F.size, wave), Pm.ravel(), alpha=np.asarray(reconstructed_alpha(Pm.ravel())))
        err = {k: np.asarray(v).reshape(F.shape) for k, v in _errors(params, c, jnp.asarray(F.ravel())).items()}
        mask = np.asarray(fidelity.needs_nonlinear(params, c, jnp.asarray(F.ravel()), NOISE)).reshape(F.shape)
        result[wave] = {"f": f.tolist(), "p_Pa": p.tolist(), "needs_nonlinear": mask.tolist(),
                        **{k: err[k].tolist() for k in ("softening", "m_hat_rel", "compaction", "x_hat", "result")}}
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
        panels = [("softening", r"$|\Delta\mu/\mu|$ error (absolute)", NOISE["softening"]),
                  ("m_hat_rel", r"$|\hat m_{nl}/\hat m_{lin}-1|$", None),
                  ("compaction", r"$|\Delta V/V|$ error (absolute)", NOISE["compaction"])]
        for ax, (key, label, noise) in zip(axes, panels):
            z = np.log10(np.maximum(err[key], 1e-16))
            im = ax.pcolormesh(f, p / 1e6, z, shading="auto", cmap="magma")
            fig.colorbar(im, ax=ax, label="log10 " + label)
            if noise is not None:
                cs = ax.contour(f, p / 1e6, z, levels=[np.log10(noise)], colors="cyan", linewidths=1.5)
                ax.clabel(cs, fmt={cs.levels[0]: f"noise {noise:g}"}, fontsize=7)
            ax.contour(f, p / 1e6, mask.astype(float), levels=[0.5], colors="white", linestyles="--", linewidths=1.2)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel(r"drive amplitude $\hat f$ (dimensionless)")
            ax.set_ylabel("pressure p (MPa)")
            ax.set_title(f"{wave} waves: closed-form error, {key}", fontsize=10)
        fig.suptitle(r"Closed form vs nonlinear element at the reconstruction's $\alpha(p)$; cyan: data noise level;"
                     " white dashed: choose_model boundary (nonlinear to the right)", fontsize=10)
        fig.tight_layout()
        save(fig, out_dir / f"fidelity_map_{wave}.png")
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_mode_args(ap, "9 nodes, 2 pressures, 12 x 6 maps",
                  "3 nodes, 1 pressure, 6 x 3 maps: one compile (a smoke run; --write-table refused)")
    ap.add_argument("--write-table", action="store_true", help="store the table in stzjax/fidelity_table.json")
    args = ap.parse_args(argv)
    if args.tiny and args.write_table:
        ap.error("--write-table with --tiny: a smoke run's table is not choose_model's")
    mode = mode_of(args)
    out = out_dir(args)
    tiny_cache(mode)
    params = STZParams()
    tab, t_tab = fidelity.build_fidelity_table(mode, params)
    tab["generated_by"] = "benchmarks/fidelity_map.py" + ("" if mode == "full" else f" --{mode}")
    print(f"fidelity table: {tab['n_points']} nonlinear solves in {t_tab:.1f} s, {tab['n_failed']} failed")
    for la, gs, gm in zip(tab["log10_alpha_over_omega"], tab["g_softening"], tab["g_m_hat"]):
        print(f"  alpha/w = {10**la:9.3g}   G_s = {gs:.4e}   G_m = {gm:.4f}")
    if args.write_table:
        write_json_table(fidelity.FIDELITY_TABLE_PATH, tab)
        print(f"wrote {fidelity.FIDELITY_TABLE_PATH}")
    maps = None
    if fidelity.FIDELITY_TABLE_PATH.exists():
        maps = heat_maps(params, mode, out)
        print(f"wrote {out}/fidelity_map_S.png, fidelity_map_P.png")
    (out / "fidelity.json").write_text(json.dumps({"mode": mode, "table": tab, "maps": maps}) + "\n")
    print(f"wrote {out / 'fidelity.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
