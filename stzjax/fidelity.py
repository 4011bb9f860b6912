"""Model fidelity: when is the closed form good enough, and `choose_model`.

The closed form linearizes sinh, cosh and tanh in x = Omega s / chi and drops m s / s0. The
fidelity map (benchmarks/fidelity_map.py) measures its error against the nonlinear element
and finds that, for x_hat = Omega s_hat / chi <= 1, the errors collapse onto

    |softening_closed - softening_nonlinear| <= G_s(alpha/w) * kappa(f) * x_hat^2
    |m_hat_nonlinear / m_hat_closed - 1|     <= G_m(alpha/w) * x_hat^2

with G_s, G_m functions of alpha/w alone (G_m -> 1/3 in the quasi-static limit alpha >> w,
where m follows tanh x). The table of G (fidelity_table.json) holds the map's maxima over both
waves, p in [0.05, 3] MPa and x_hat <= 1, at log-spaced alpha/w nodes; between nodes the
largest of the four nearest node values is used, times a safety factor. The compaction error follows from the m_hat
error through Eq. 11. Past x_hat = 1 the expansion is not trusted: the rule picks the
nonlinear element.

The promise -- the chosen model's error is at most `tol` against the nonlinear reference --
is tested at random points (tests/test_fidelity.py).

The table is built by `python -m stzjax.fidelity` (build_fidelity_table; benchmarks/fidelity_map.py draws its
heat maps) and records fidelity_fingerprint() of the code that built it (stzjax.artefacts).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import closed_form as cf
from .choices import DEFAULT_DRIVE, check_choice
from .evaluators import closed_observables, element_observables
from .artefacts import FINGERPRINT_DIGITS, fingerprint_of
from .jit import compiled
from .params import Condition, STZParams, take_rows

FIDELITY_TABLE_PATH = Path(__file__).with_name("fidelity_table.json")
#: The fidelity rule's default absolute tolerances per observable (model "auto" outside a calibration, `stzjax
#: predict`, the chi(t) dynamics): the one place they are set. A calibration's auto mask uses noise sd / 3 instead
#: (calibration.adapter.auto_tolerances).
DEFAULT_TOL = {"softening": 1e-4, "compaction": 1e-7}
OBSERVABLES = ("softening", "m_hat", "compaction")
SAFETY = 1.25
TRUSTED_X_HAT_MAX = 1.0


def load_fidelity_table(path=FIDELITY_TABLE_PATH) -> dict:
    """{'log10_alpha_over_omega': (n,), 'g_softening': (n,), 'g_m_hat': (n,), ...}."""
    with open(path) as fh:
        doc = json.load(fh)
    return {k: np.asarray(v, dtype=float) if isinstance(v, list) else v for k, v in doc.items()}


_TABLE = None


def _table():
    global _TABLE
    if _TABLE is None:
        _TABLE = load_fidelity_table()
    return _TABLE


def _envelope(nodes, values, log_aw):
    """Largest node value among the two bracketing nodes and one more on each side (G has a
    local peak and a dip near alpha/w ~ 0.5 that a two-node bracket could undercut), clamped at
    the ends, times SAFETY."""
    vals = jnp.asarray(values)
    n = len(nodes)
    idx = jnp.clip(jnp.searchsorted(jnp.asarray(nodes), log_aw), 1, n - 1)
    near = jnp.stack([vals[jnp.clip(idx + k, 0, n - 1)] for k in (-2, -1, 0, 1)])
    return SAFETY * jnp.max(near, axis=0)


def error_bounds(params: STZParams, cond: Condition, f, drive: str = DEFAULT_DRIVE) -> dict:
    """Bounds on the closed form's errors at (cond, f), from the fidelity table (jit-able).

    The table's G were measured against the stress-driven element; at the strain drive the bound is taken at the
    closed form's stress amplitude |mu*| f (closed_form.drive_stress), where the element's root stress differs
    from it at order x_hat^2 (tests/test_fidelity.py checks the promise against the strain-driven element).

    Returns {'softening': absolute, 'm_hat': absolute, 'compaction': absolute, 'x_hat': x_hat};
    bounds are +inf where x_hat > TRUSTED_X_HAT_MAX (the closed form is not trusted there).
    """
    tab = _table()
    f = jnp.asarray(f, dtype=float)
    log_aw = jnp.log10(cond.alpha / cond.omega)
    x = cf.x_hat(params, cond, f, drive)
    g_s = _envelope(tab["log10_alpha_over_omega"], tab["g_softening"], log_aw)
    g_m = _envelope(tab["log10_alpha_over_omega"], tab["g_m_hat"], log_aw)
    e_soft = g_s * cf.kappa(params, cond, f) * x**2
    rel_m = g_m * x**2
    m_lin = cf.m_hat_linear(params, cond, f, drive)
    # Eq. 11: dV depends on m_hat^2 through (Lambda^2/2) epsM; |m_n/m_l - 1| <= e gives
    # |m_l^2 - m_n^2| <= m_l^2 ((1 + e)^2 - 1).
    lam = cf.stz_density(cf.chi(params, cond, f))
    ex0 = cf.volume_excess(params, cf.chi(params, cond, 0.0), 0.0)
    dm2 = m_lin**2 * (2 * rel_m + rel_m**2)
    e_comp = 0.5 * lam**2 * params.epsM * dm2 / (1.0 + ex0)
    bad = x > TRUSTED_X_HAT_MAX
    inf = jnp.inf
    return {
        "softening": jnp.where(bad, inf, e_soft),
        "m_hat": jnp.where(bad, inf, rel_m * m_lin),
        "compaction": jnp.where(bad, inf, e_comp),
        "x_hat": x,
    }


def needs_nonlinear(params: STZParams, cond: Condition, f, tol, observables=("softening", "compaction"),
                    drive: str = DEFAULT_DRIVE):
    """Boolean mask (broadcast of cond, f): True where the closed form's bound exceeds `tol`.

    tol: absolute tolerance, a scalar or a dict {observable: tol} (e.g. the data's noise sd per
    family). drive: what f is (stzjax.choices.DRIVES). jit-able; the calibration's `auto` model uses it per data
    point.
    """
    bounds = error_bounds(params, cond, f, drive)
    mask = jnp.zeros(jnp.shape(bounds["x_hat"]), dtype=bool)
    for name in observables:
        check_choice("observable", name, OBSERVABLES)
        t = tol[name] if isinstance(tol, dict) else tol
        mask = mask | (bounds[name] > t)
    return mask


def choose_model(params: STZParams, cond: Condition, f, tol, observables=("softening", "compaction"),
                 drive: str = DEFAULT_DRIVE) -> str:
    """The cheapest model meeting `tol` at every point of (cond, f): 'closed' or 'nonlinear'.

    For a scene pass its whole grid; for per-point choices use `needs_nonlinear`.
    """
    mask = np.asarray(needs_nonlinear(params, cond, f, tol, observables, drive))
    return "nonlinear" if bool(mask.any()) else "closed"


def closed_form_errors(params: STZParams, cond: Condition, f, drive: str = "stress") -> dict:
    """Measured errors of the closed form against the nonlinear element at scalar (cond, f), both in the drive
    convention `drive` (the table's G are measured with the stress drive, the element's own coordinate);
    vmap for batches. {'softening', 'm_hat', 'compaction': absolute; 'm_hat_rel':
    |m_n / m_l - 1|; 'kappa', 'x_hat'; 'result': the element's code (0 ok)}."""
    nl = element_observables(params, cond, f, drive=drive)
    cl = closed_observables(params, cond, f, drive=drive)
    return {
        "softening": jnp.abs(nl.softening - cl.softening),
        "m_hat": jnp.abs(nl.m_hat - cl.m_hat),
        "m_hat_rel": jnp.abs(nl.m_hat / cl.m_hat - 1.0),
        "compaction": jnp.abs(nl.compaction - cl.compaction),
        "kappa": cf.kappa(params, cond, f),
        "x_hat": cl.x_hat,
        "result": nl.result,
    }




def fidelity_fingerprint() -> str:
    """sha256 (hex) of what the fidelity table's G values depend on: the nonlinear stress-driven element's vector
    field (what element_observables integrates) and the closed form's softening, m_hat and compaction, each at fixed
    inputs (fractional parts of k sqrt(p), no RNG stream), rounded to FINGERPRINT_DIGITS digits, with OBSERVABLES
    and TRUSTED_X_HAT_MAX. build_fidelity_table stores it in fidelity_table.json; a difference means
    the table was made by other code (tests/test_fidelity.py checks it, and recomputes one node's G)."""
    import math

    import jax

    from .element import ElementArgs, vector_field
    from .params import make_condition

    k = np.arange(1, 25, dtype=float)
    u = [np.mod(k * math.sqrt(q), 1.0) for q in (2.0, 3.0, 5.0, 7.0, 11.0, 13.0)]
    args = ElementArgs(a=jnp.asarray(10.0 ** (4 * u[0] - 2)), x_hat=jnp.asarray(3 * u[1]), K=jnp.asarray(1 + u[2]),
                       r0=jnp.asarray(0.7 * u[3]), m_scale=jnp.asarray(0.05 + 0.9 * u[4]))
    y = jnp.stack([2 * u[5] - 1, u[2], u[3], u[4]], axis=1)
    axes = ElementArgs(a=0, x_hat=0, K=0, r0=0, m_scale=0)
    vf = jax.vmap(vector_field("nonlinear", "stress"), in_axes=(0, 0, axes))(jnp.asarray(u[0]), y, args)
    params = STZParams()
    closed = []
    for wave, p_pa, alpha, f in (("S", 0.071e6, 3e4, 1e-6), ("P", 0.283e6, 1e5, 3e-5), ("S", 1.0e6, 3e3, 1e-4)):
        cond = make_condition(wave, p_pa, alpha=alpha, modulus0=2400.0 * 200.0**2, omega=2 * math.pi * 5e3)
        obs = closed_observables(params, cond, jnp.asarray(f), drive="stress")
        closed += [obs.softening, obs.m_hat, obs.compaction]
    vals = np.concatenate([np.asarray(vf).ravel(), np.asarray(jnp.stack(closed))])
    return fingerprint_of(vals, "values", FINGERPRINT_DIGITS, observables=list(OBSERVABLES),
                          x_hat_max=TRUSTED_X_HAT_MAX)


#: The build's grid per size: (alpha/w nodes, pressures, drives per (wave, pressure, node)).
BUILD_GRIDS = {"full": (17, 4, 8), "quick": (9, 2, 5), "tiny": (3, 1, 3)}


def reconstruction_conditions(waves, p, alpha_over_omega=None, alpha=None) -> Condition:
    """A flat batched Condition of the reconstruction's cell (rho 2400 kg/m^3, L 18.5 mm, v0(p) of its laws, the
    fundamental's frequency) at waves (n,) 'S'/'P', pressures p (n,) Pa and alpha (n,) 1/s (or alpha/w)."""
    from .params import fundamental_omega, reconstructed_v0

    waves = np.asarray(waves)
    v0 = np.where(waves == "P", np.asarray(reconstructed_v0("P", p)), np.asarray(reconstructed_v0("S", p)))
    omega = np.asarray(fundamental_omega(v0))
    a = alpha if alpha is not None else alpha_over_omega * omega
    n = len(p)
    return Condition(is_p=jnp.asarray((waves == "P").astype(float)), p=jnp.asarray(p, dtype=float),
                     modulus0=jnp.asarray(2400.0 * v0**2), omega=jnp.asarray(omega), alpha=jnp.asarray(a, dtype=float),
                     rho=jnp.full(n, 2400.0), L=jnp.full(n, 0.0185))


def _errors_at_points(params, cond, f):
    return jax.vmap(closed_form_errors, (None, 0, 0))(params, cond, f)


def batched_errors():
    """closed_form_errors vmapped over (cond, f) and jitted (compiled once per batch shape)."""
    return compiled(_errors_at_points)


def build_fidelity_table(size: str = "full", params: STZParams | None = None) -> tuple[dict, float]:
    """The fidelity table (fidelity_table.json's document) and the seconds its element solves took: at
    BUILD_GRIDS[size] log-spaced alpha/w nodes on [0.02, 100], the maxima over S and P, p in [0.05, 3] MPa and
    x_hat in [1e-3, 1] of G_s = err_softening / (kappa x_hat^2) and G_m = |m_n/m_l - 1| / x_hat^2 (failed solves
    counted, not used)."""
    import time

    from .version import __version__

    check_choice("size", size, tuple(BUILD_GRIDS))
    params = STZParams() if params is None else params
    n_nodes, n_p, n_f = BUILD_GRIDS[size]
    nodes = np.linspace(np.log10(0.02), np.log10(100.0), n_nodes)
    pressures = np.geomspace(0.05e6, 3e6, n_p)
    waves, ps, las, fs = [], [], [], []
    for w, p, la in [(w, p, a) for w in ("S", "P") for p in pressures for a in nodes]:
        # f chosen so that x_hat spans 1e-3..1 at this condition (x_hat is linear in f to first order)
        c = reconstruction_conditions(np.array([w]), np.array([p]), alpha_over_omega=np.array([10**la]))
        c1 = take_rows(c, 0)
        x_per_f = float(cf.x_hat(params, c1, 1e-9, drive="stress")) / 1e-9
        for x in np.geomspace(1e-3, 1.0, n_f):
            waves.append(w)
            ps.append(p)
            las.append(la)
            fs.append(x / x_per_f)
    c = reconstruction_conditions(np.array(waves), np.array(ps), alpha_over_omega=10 ** np.array(las))
    t = time.perf_counter()
    err = {k: np.asarray(v) for k, v in batched_errors()(params, c, jnp.asarray(fs)).items()}
    elapsed = time.perf_counter() - t
    ok = err["result"] == 0
    x = err["x_hat"]
    g_s = np.where(ok & (x <= TRUSTED_X_HAT_MAX), err["softening"] / (err["kappa"] * x**2), 0.0)
    g_m = np.where(ok & (x <= TRUSTED_X_HAT_MAX), err["m_hat_rel"] / x**2, 0.0)
    las = np.asarray(las)
    tab = {
        "log10_alpha_over_omega": nodes.tolist(),
        "g_softening": [float(g_s[las == la].max()) for la in nodes],
        "g_m_hat": [float(g_m[las == la].max()) for la in nodes],
        "pressures_Pa": pressures.tolist(),
        "x_hat_max": TRUSTED_X_HAT_MAX,
        "n_points": int(len(fs)),
        "n_failed": int((~ok).sum()),
        "generated_by": "python -m stzjax.fidelity" + ("" if size == "full" else f" --{size}"),
        "stzjax_version": __version__,
        # of the code that computed these G (tests/test_fidelity.py: a table made by other code fails)
        "fingerprint": fidelity_fingerprint(),
    }
    return tab, elapsed


def main(argv=None) -> int:
    """python -m stzjax.fidelity [--quick | --tiny] [--out PATH]: build the fidelity table and write it (default: the
    package's fidelity_table.json, which the rule reads)."""
    import argparse

    ap = argparse.ArgumentParser(description="build the closed form's fidelity table (stzjax.fidelity)")
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help=f"the quick grid {BUILD_GRIDS['quick']} (not the package's)")
    size.add_argument("--tiny", action="store_true", help=f"the tiny grid {BUILD_GRIDS['tiny']} (a smoke run)")
    ap.add_argument("--out", default=str(FIDELITY_TABLE_PATH))
    a = ap.parse_args(argv)
    from .artefacts import write_json_table
    from .cache import enable_compilation_cache
    from .runtime import configure

    configure()  # this process is ours: float64 (stzjax.runtime), else every element solve raises PrecisionError
    enable_compilation_cache()
    tab, seconds = build_fidelity_table("quick" if a.quick else "tiny" if a.tiny else "full")
    write_json_table(a.out, tab)
    print(f"fidelity table: {tab['n_points']} element solves in {seconds:.1f} s, {tab['n_failed']} failed; wrote {a.out}")
    return 0


__all__ = [
    "DEFAULT_TOL", "FIDELITY_TABLE_PATH", "OBSERVABLES", "TRUSTED_X_HAT_MAX", "batched_errors",
    "build_fidelity_table", "choose_model", "closed_form_errors", "error_bounds", "fidelity_fingerprint",
    "load_fidelity_table", "needs_nonlinear", "reconstruction_conditions",
]


if __name__ == "__main__":
    raise SystemExit(main())
