"""The axes a table of the strain-controlled element needs (issue 25 item 1), measured before building one.

Strain-driven (gamma = f sin(w t)), the plastic strain feeds back into the stress, so the element's steady state
depends on four numbers, not the stress-driven table's three: log10 alpha/w, x_hat (at the nominal stress
modulus0 f), r0 and kappa (closed_form.kappa: the quasi-static softening is kappa / (1 + kappa)). This study
measures, with the strain-driven deviation form (element.strain_deviation_vector_field) shot at the table's node
settings (element_table.node_config, rtol 1e-10):

1. the kappa the data reach: kappa at every point of the shipped reconstruction and of the materials set
   (benchmarks/materials.py, at their truths), with its largest value and quantiles;
2. the Chebyshev series along the axis q = kappa / (1 + kappa) (the quasi-static softening: kappa's data span
   0.05 to 6, item 1, so an axis in kappa itself would spend its nodes on large kappa) on [0, Q_MAX] at points
   spread over the stress table's domain (corners and the interior): the largest coefficient beyond degree n (the
   truncation error of a degree-n table axis) for L_c, L_s, L_m, defined as the stress table's (log ratios to the
   linear strain-driven element, so L = 0 is the closed form);
   Points sit at their (x_hat, r0) in one of two coordinates (--coordinates): nominal (at the stress modulus0 f,
   the stress table's) or effective (at the linear strain-driven element's stress amplitude |mu| modulus0 f);
3. the kappa -> 0 limit: the series at kappa = 0 against the stress-driven table (element_table.logratios) at the
   same (alpha/w, x_hat, r0), where the two elements coincide (the stress is then sin(w t) exactly): the
   difference must be within the stress table's stated error;
4. the node cost: seconds and steps per node (compiled, warm), to size the build.

    python benchmarks/strain_table_axes.py            # -> results/strain_table_axes.json
    python benchmarks/strain_table_axes.py --coordinates nominal   # -> results/strain_table_axes_nominal.json
    python benchmarks/strain_table_axes.py --tiny --out /tmp/w   # 3 points, 9 kappa nodes
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from _common import RESULTS, machine, write

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np

from stzjax import closed_form as cf
from stzjax import element_table as et
from stzjax.element import (TWO_PI, ElementArgs, compress_amplitude, saturated_scale, strain_deviation_m,
                            strain_deviation_vector_field)
from stzjax.orbit import shoot

#: the axis q = kappa / (1 + kappa) on [0, Q_MAX]: kappa <= 9 (quasi-static softening up to 90 %)
Q_MAX = 0.9
N_KAPPA = 17
#: (log10 alpha/w, x_hat, r0): interior points and the stress table's corners (its edge_* test points among them)
POINTS = [(-1.5, 2.0, 0.1), (0.0, 5.0, 0.3), (1.0, 8.0, 0.5), (2.0, 12.0, 0.6), (3.5, 13.5, 0.7),
          (-1.9, 13.9, 0.74), (0.5, 0.5, 0.05), (3.9, 1.0, 0.02), (-1.0, 9.0, 0.2)]
DEGREES = (4, 6, 8, 10, 12)
#: where a point's (x_hat, r0) sit as kappa varies: at the nominal stress modulus0 f, or at the linear strain-driven
#: element's stress amplitude |mu| modulus0 f (the stress the element actually carries, to first order)
COORDINATES = ("effective", "nominal")


def strain_logratios(log10_aw, x_hat, r0, kappa, config):
    """(L_c, L_s, L_m), result code and steps of the strain-driven element in table coordinates (scalars).

    L_c = log(Q_c / Q_c_lin), L_s = log(Q_s / Q_s_lin): the first-harmonic projections of the plastic-strain rate
    over their values in the linear strain-driven element, Q_c_lin = pi (1 - Re mu), Q_s_lin = -pi Im mu with
    mu = (a - 2 pi i) / (a (1 + kappa) - 2 pi i) (the closed form's modulus over modulus0, a = 2 pi alpha / w);
    L_m = log(m_hat / m_sat), m_sat = m_lin / sqrt(1 + m_lin^2), m_lin = |m phasor| of that linear element."""
    a = TWO_PI * 10.0**log10_aw
    mu = (a - TWO_PI * 1j) / (a * (1.0 + kappa) - TWO_PI * 1j)
    m_ph = a / (a - TWO_PI * 1j) * x_hat * 1j * mu  # element.linear_phasors, strain drive
    m_scale = saturated_scale(x_hat * a / jnp.sqrt(a**2 + TWO_PI**2))  # element.element_args' (the stress drive's)
    args = ElementArgs(a=a, x_hat=x_hat, K=kappa / x_hat, r0=r0, m_scale=m_scale)
    sig0, u0 = jnp.real(1j * mu), compress_amplitude(m_ph) / m_scale
    d0 = strain_deviation_m(0.0, jnp.stack([sig0, u0]), args)
    out = shoot(strain_deviation_vector_field(), args, jnp.stack([sig0, d0]), 3, strain_deviation_m,
                config.replace(adjoint=dfx.RecursiveCheckpointAdjoint()))
    qc, qs = 2.0 * out.y_half[3], 2.0 * out.y_half[4]
    m_lin = jnp.abs(m_ph)
    vals = jnp.stack([qc / (math.pi * (1.0 - jnp.real(mu))), qs / (-math.pi * jnp.imag(mu)),
                      out.ext * m_scale / saturated_scale(m_lin)])
    return jnp.log(vals), out.code, out.stats[0]


SOLVE = {regime: jax.jit(jax.vmap(lambda la, xh, r0, k, regime=regime: strain_logratios(
    la, xh, r0, k, et.node_config(regime)))) for regime in ("nonstiff", "stiff")}


def solve_nodes(la, xh, r0, kappa):
    """L (n, 3), codes (n,), steps (n,): every node on the table's node solver of its regime (stiffness > 100:
    Kvaerno5)."""
    la, xh, r0, kappa = np.broadcast_arrays(*(np.asarray(v, float) for v in (la, xh, r0, kappa)))
    stiff = et.node_stiffness(la, xh) > et.NODE_STIFF_THRESHOLD
    L, code, steps = np.zeros(la.shape + (3,)), np.zeros(la.shape, int), np.zeros(la.shape)
    for regime, mask in (("stiff", stiff), ("nonstiff", ~stiff)):
        if mask.any():
            out = SOLVE[regime](*(jnp.asarray(v[mask]) for v in (la, xh, r0, kappa)))
            L[mask], code[mask], steps[mask] = (np.asarray(v) for v in out)
    return L, code, steps


def chebyshev_1d(values: np.ndarray) -> np.ndarray:
    """Chebyshev coefficients from values at the Gauss nodes et.chebyshev_nodes(n) (first axis)."""
    n = values.shape[0]
    j = np.arange(n)
    M = np.cos(np.pi * np.outer(j, j + 0.5) / n) * (2.0 / n)
    M[0] *= 0.5
    return M @ values


def _kappa_at_points(params, ds, alpha) -> np.ndarray:
    """kappa at every point of ds's softening, compaction and dissipation families."""
    conds = ds.make_conditions(jnp.asarray(alpha))
    ks = []
    for fam in (ds.softening, ds.compaction, ds.dissipation):
        if len(fam):
            pts = jax.tree_util.tree_map(lambda x: x[np.asarray(fam.cond_idx)], conds)
            ks.append(np.asarray(cf.kappa(params, pts, jnp.asarray(fam.f_hat))))
    return np.concatenate(ks)


def kappa_of_datasets() -> dict:
    """kappa's size, largest value and quantiles over the shipped reconstruction and the materials set's committed
    datasets, at their generating parameters."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import materials as mt

    from stzjax.data import load_dataset, reconstructed_path
    from stzjax.params import STZParams, reconstructed_alpha

    recon = load_dataset(reconstructed_path())
    out = {"reconstruction": _kappa_at_points(STZParams(), recon, reconstructed_alpha(recon.pressures))}
    mats = {m["index"]: m for m in json.loads((RESULTS / "materials.json").read_text())["materials"]}
    for i, m in sorted(mats.items()):
        folder = RESULTS / "materials_data" / f"material_{i}"
        if (folder / "metadata.json").is_file():
            params, alpha, _, _ = mt.conditions_of(m)
            out[f"material_{i}"] = _kappa_at_points(params, load_dataset(folder), alpha)
    return {name: {"n": int(k.size), "max": float(k.max()), "q50": float(np.quantile(k, 0.5)),
                   "q99": float(np.quantile(k, 0.99))} for name, k in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--coordinates", choices=COORDINATES, default="effective",
                    help="x_hat and r0 of the points at the linear stress amplitude |mu| modulus0 f (effective) or at "
                         "modulus0 f (nominal)")
    a = ap.parse_args(argv)
    t_all = time.perf_counter()
    points = POINTS[:3] if a.tiny else POINTS
    n_kappa = 9 if a.tiny else N_KAPPA
    q = 0.5 * Q_MAX * (et.chebyshev_nodes(n_kappa) + 1.0)
    kappa = q / (1.0 - q)
    table = et.default_table()
    acc = et.table_info()["max_abs_error"]
    rows = []
    for la, xh, r0 in points:
        # effective: x_hat and r0 at the linear element's stress amplitude |mu| modulus0 f; nominal: at modulus0 f
        a_w = TWO_PI * 10.0**la
        scale = np.abs((a_w - TWO_PI * 1j) / (a_w * (1.0 + kappa) - TWO_PI * 1j)) if a.coordinates == "effective" else 1.0
        args = (np.full(n_kappa, la), xh / scale, r0 / scale, kappa)
        solve_nodes(*args)  # compile (and warm) first: the timed call is the node cost
        t = time.perf_counter()
        L, code, steps = solve_nodes(*args)
        seconds = time.perf_counter() - t
        ok = bool(np.all(code == 0))
        row = {"log10_alpha_over_omega": la, "x_hat": xh, "r0": r0, "all_ok": ok, "codes": sorted(set(code.tolist())),
               "seconds_per_node": seconds / n_kappa, "mean_steps": float(steps.mean()),
               "max_steps": float(steps.max()), "stiff": bool(et.node_stiffness(la, xh) > et.NODE_STIFF_THRESHOLD)}
        if ok:
            c = chebyshev_1d(L)  # (n_kappa, 3)
            row["tail_beyond_degree"] = {str(n): dict(zip(et.OUTPUTS, np.max(np.abs(c[n:]), 0).tolist()))
                                         for n in DEGREES if n < n_kappa}
            at_zero = np.sum(c * ((-1.0) ** np.arange(n_kappa))[:, None], 0)  # T_n(-1) = (-1)^n: q = 0
            stress = np.asarray(et.logratios(table, la, xh, r0)[:3])
            row["kappa0_minus_stress_table"] = dict(zip(et.OUTPUTS, (at_zero - stress).tolist()))
            row["L_at_q_max_minus_q0"] = dict(zip(et.OUTPUTS, (np.sum(c, 0) - at_zero).tolist()))
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("log10_alpha_over_omega", "x_hat", "r0", "all_ok", "seconds_per_node")}),
              flush=True)
    kap = kappa_of_datasets()
    worst = {}
    for n in DEGREES:
        vals = [max(r["tail_beyond_degree"][str(n)].values()) for r in rows if r["all_ok"] and str(n) in
                r.get("tail_beyond_degree", {})]
        if vals:
            worst[str(n)] = max(vals)
    doc = {
        "study": "strain_table_axes", "mode": "tiny" if a.tiny else "full", "machine": machine(),
        "coordinates": a.coordinates,
        "q_max": Q_MAX, "kappa_max": Q_MAX / (1.0 - Q_MAX), "n_kappa": n_kappa, "node_rtol": et.NODE_RTOL,
        "stress_table_max_abs_error": acc, "points": rows,
        "worst_tail_beyond_degree": worst,
        "max_kappa0_minus_stress_table": max(max(abs(v) for v in r["kappa0_minus_stress_table"].values())
                                             for r in rows if r["all_ok"]),
        "kappa_of_datasets": kap,
        "total_s": time.perf_counter() - t_all,
    }
    Path(a.out).mkdir(parents=True, exist_ok=True)
    write(a.out, "strain_table_axes.json" if a.coordinates == "effective" else "strain_table_axes_nominal.json", doc)
    print(json.dumps({k: doc[k] for k in ("worst_tail_beyond_degree", "max_kappa0_minus_stress_table")}, indent=1))
    print(json.dumps(kap, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
