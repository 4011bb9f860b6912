"""The stress-driven nonlinear element against an independent numpy/scipy implementation, and the element table's
staleness.

tests/independent_element.py solves the element's periodic steady state from the model card alone (original
variables m and gpl, scipy solve_ivp BDF with an analytic Jacobian at rtol 1e-12, periods integrated until the
state repeats (secant-accelerated), full-period quadratures; see its docstring). Here it is compared with
  (a) stzjax.solve.steady_state (the diffrax direct solve: Kvaerno5 on the deviation form where stiff) and
  (b) the table, stzjax.element_table.steady_state, and its log-ratios L_c, L_s, L_m (element_table docstring:
      1 + qc / pi = 1 + kappa r exp(L_c), J'' = kappa alpha w / (alpha^2 + w^2) exp(L_s), m_hat = m_scale exp(L_m)),
at stiffness alpha cosh(x_hat) / w = 1e5, 1e7, at the corner of the table's domain (alpha / w = 1e4, x_hat = 13.99,
r0 = 0.749: stiffness 5.9e9) and at 6 seeded random points of the domain. The table was built from, and so far only
checked against, the deviation-form solver (et.solve_points); this reference shares none of its code (nor the
Riccati-collocation reference of tests/test_stiff_element.py: a second, independent method).

Staleness: element_table.element_fingerprint() (a sha256 of the node vector field's values at fixed inputs and of the
build settings) must equal the one stored in the table, build() must store it, and three nodes recomputed with the
table's own node solver must equal the table there.

Tolerances are a few times the differences achieved (listed per test, measured 2026-12-16 on the 2-core dev
machine: jax 0.10.2 CPU, scipy 1.17.1, diffrax 0.7.2); where a difference is the library's own error the comment
says so. Cost: ~17 s of CPU in this process (mostly importing jax and tracing the jax solves: steady_state's two
regimes ~8 s, the node solver ~3 s) and ~9 s in the reference's worker process, which runs alongside.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from stzjax import element_table as et
from stzjax.params import RECON_PRESSURES_MPA, STZParams, fundamental_omega, reconstructed_condition, reconstructed_v0
from stzjax.results import describe_result
from stzjax.solve import steady_state

import independent_element as ie  # tests/ is on pytest's pythonpath (pyproject.toml)

#: one worker runs the whole file (make test: --dist loadgroup), so the module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_independent_element")


# ----------------------------------------------------------------------------- test points
def place(wave: str, p_mpa: float, log10_aw: float, x_hat: float, r0: float):
    """(params, cond, f) at table coordinates (log10 alpha/w, x_hat, r0): the paper's parameters and the
    reconstruction's condition at p (its v0 and omega = pi v0 / L, alpha = 10^log10_aw omega); the drive f solves
    x_hat(f) = x_hat (Omega modulus0 f / chi(f), own coefficients), and s0_over_p sets r0 = s_hat / s0."""
    p = p_mpa * 1e6
    w = float(fundamental_omega(reconstructed_v0(wave, p)))
    cond = reconstructed_condition(wave, p, alpha=10.0**log10_aw * w)
    base = STZParams()
    f = brentq(lambda lf: ie.coefficients(base, cond, math.exp(lf)).x_hat - x_hat, math.log(1e-10), math.log(1e-2),
               xtol=1e-15, rtol=1e-15)
    f = math.exp(f)
    s_hat = float(cond.modulus0) * f
    return STZParams(s0_over_p=s_hat / (r0 * p)), cond, f


#: name: (wave, p in MPa, log10 alpha/w, x_hat, r0); x_hat = arccosh(target stiffness / (alpha / w))
NAMED = {
    "stiffness_1e5": ("S", 0.141, 1.0, math.acosh(1e5 / 10.0), 0.5),
    "stiffness_1e7": ("P", 0.566, 2.0, math.acosh(1e7 / 100.0), 0.6),
    "table_corner": ("S", 0.071, 4.0, 13.99, 0.749),  # stiffness 1e4 cosh(13.99) = 5.9e9
}


def random_specs(n: int = 6, seed: int = 20261216) -> dict:
    rng = np.random.default_rng(seed)
    la = rng.uniform(*et.LOG10_AW, n)
    xh = rng.uniform(0.05, et.TABLE_X_HAT_MAX, n)
    r0 = rng.uniform(0.02, et.R0_MAX, n)
    waves = rng.choice(["S", "P"], n)
    ps = rng.choice(RECON_PRESSURES_MPA, n)
    return {f"random_{i}": (str(waves[i]), float(ps[i]), float(la[i]), float(xh[i]), float(r0[i])) for i in range(n)}


SPECS = {**NAMED, **random_specs()}
NAMES = list(SPECS)
POINTS = {name: place(*spec) for name, spec in SPECS.items()}


def as_jax(params, cond, f):
    """Every leaf a float64 array (traced, not static: one compile per solver regime, not per value)."""
    to = lambda t: jax.tree.map(lambda v: jnp.asarray(v, dtype=float), t)  # noqa: E731
    return to(params), to(cond), jnp.asarray(f, dtype=float)


def rel(x, y) -> float:
    return abs(float(x) / float(y) - 1.0)


#: alpha / w of the reference's linear-limit check (x_hat = LINEAR_X_HAT, r0 = 0)
LINEAR_AW = (0.1, 30.0)
LINEAR_X_HAT = 1e-5


def reference_jobs() -> dict:
    """key -> periodic_orbit arguments of every reference orbit the tests use."""
    jobs = {name: ie.orbit_args(ie.coefficients(*POINTS[name])) for name in NAMES}
    jobs.update({("linear", aw): (aw, LINEAR_X_HAT, 0.0) for aw in LINEAR_AW})
    return jobs


# ----------------------------------------------------------------------------- fixtures (module-scoped)
@pytest.fixture(scope="module", autouse=True)
def orbits():
    """key -> the reference orbit (independent_element.periodic_orbit), ~1-1.5 s each, ~12 s in all.

    They are solved in one spawned worker process (numpy / scipy only, no jax), started when the module's first
    test starts, so that they run while this process traces and compiles the jax solves that the first tests need
    (the node check, steady_state): the file then takes ~the jax time, not the sum. A pool that cannot start, or a
    job that fails there, is solved here instead (a failure then raises here, with its traceback)."""
    jobs = reference_jobs()
    try:
        pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        futures = {key: pool.submit(ie.periodic_orbit, *args) for key, args in jobs.items()}
    except Exception:  # pragma: no cover - no process pool here: all jobs run in this process
        pool, futures = None, {}
    done = {}

    def get(key):
        if key not in done:
            try:
                done[key] = futures[key].result()
            except Exception:
                done[key] = ie.periodic_orbit(*jobs[key])
        return done[key]

    yield get
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)


@pytest.fixture(scope="module")
def refs(orbits):
    """The reference's observables at every point."""
    out = {}
    for name in NAMES:
        co = ie.coefficients(*POINTS[name])
        out[name] = {"co": co, "obs": ie.observables(co, orbits(name))}
    return out


@pytest.fixture(scope="module")
def direct():
    """stzjax.solve.steady_state at every point (its own solver choice per point, as a user gets it)."""
    out = {}
    for name in NAMES:
        ss = steady_state(*as_jax(*POINTS[name]), kind="nonlinear", drive="stress")
        out[name] = {k: float(np.asarray(getattr(ss, k))) for k in ("modulus_ratio", "tan_delta", "m_hat", "result")}
    return out


@pytest.fixture(scope="module")
def table():
    """element_table.steady_state, its coordinates and log-ratios at every point, in one batched call."""
    pts = [as_jax(*POINTS[n]) for n in NAMES]
    stack = lambda trees: jax.tree.map(lambda *v: jnp.stack(v), *trees)  # noqa: E731
    params, cond, f = stack([p[0] for p in pts]), stack([p[1] for p in pts]), jnp.stack([p[2] for p in pts])

    def evaluate(params, cond, f):
        coords = et.table_coordinates(params, cond, f)
        return et.steady_state(params, cond, f), coords, et.logratios(et.default_table(), *coords)[:3]

    tb, coords, logs = jax.jit(evaluate)(params, cond, f)
    return {n: {"modulus_ratio": float(tb.modulus_ratio[i]), "softening": float(tb.softening[i]),
                "tan_delta": float(tb.tan_delta[i]), "m_hat": float(tb.m_hat[i]), "result": int(tb.result[i]),
                "coords": [float(c[i]) for c in coords], "L": dict(zip(et.OUTPUTS, (float(v[i]) for v in logs)))}
            for i, n in enumerate(NAMES)}


# ----------------------------------------------------------------------------- staleness
REBUILD = "rebuild it with `python -m stzjax.element_table` (minutes) and commit stzjax/element_table.npz"


def test_table_fingerprint_is_current():
    """The table records the fingerprint of the code that built it; it must be this code's."""
    stored = et.table_info().get("fingerprint")
    assert stored is not None, f"element_table.npz records no fingerprint: {REBUILD}"
    now = et.element_fingerprint()
    assert stored == now, (f"element_table.npz is stale: it was built by code with fingerprint {stored}, the code "
                           f"now gives {now} (the node vector field or the build settings changed, "
                           f"element_table.build_settings()): {REBUILD}")


def test_fingerprint_sees_changes(monkeypatch):
    """The fingerprint is deterministic, and changes with the vector field (its Pc component scaled by 1 + 1e-8)
    and with a build setting (NODE_RTOL)."""
    now = et.element_fingerprint()
    assert et.element_fingerprint() == now
    original = et.deviation_vector_field

    def perturbed():
        vf = original()
        return lambda t, y, args: vf(t, y, args) * jnp.array([1.0, 1.0 + 1e-8, 1.0])

    monkeypatch.setattr(et, "deviation_vector_field", perturbed)
    assert et.element_fingerprint() != now
    monkeypatch.setattr(et, "deviation_vector_field", original)
    assert et.element_fingerprint() == now
    monkeypatch.setattr(et, "NODE_RTOL", 1e-11)
    assert et.element_fingerprint() != now


#: node indices (i_a, i_x, i_r) into node_grid (index 0 is each axis's top: Chebyshev-Gauss nodes run downwards):
#: the domain's low-alpha/w edge at the largest r0 (alpha/w 0.010, x_hat 8.90, r0 0.745: stiffness 37), a middle
#: node (0.065, 5.63, 0.434: 9.0) and one at small r0 (5.1, 1.86, 0.005: 17). All three are solved by the nonstiff
#: node solver (Dopri8), as they were in the build. Stiff nodes (72% of the table; Kvaerno5) would check the other
#: solver too, but tracing the vmapped Kvaerno5 shooting costs ~10 s of CPU (15-35 s on the loaded dev machine)
#: against ~3 s for Dopri8; the stiff solver's settings are in the fingerprint, and the stiff regime is what the
#: steady_state comparisons below check against the independent reference.
NODES = [(47, 16, 0), (36, 22, 4), (25, 30, 9)]


@pytest.mark.long  # three node solves (~40 s cold); make test catches a stale table by its fingerprint (above)
def test_table_nodes_recomputed():
    """Three nodes solved again with the table's node solver (element_table.solve_points) equal the table's
    interpolant there to the accuracy the table claims (table_info()["max_abs_error"], ~1e-5; achieved <= 1.1e-13:
    the table interpolates its nodes): a table built by other code, or a changed node solve, shows here even when
    the fingerprint was not updated."""
    la, xh, rh = et.node_grid()
    pts = [np.array([g[i] for i in NODES]) for g in (la, xh, rh)]
    stiff = et.node_stiffness(pts[0], pts[1])
    assert np.all(stiff < 0.5 * et.NODE_STIFF_THRESHOLD), stiff  # one regime: one compile
    solved = et.solve_points(*pts, batch=len(NODES))
    tab = np.stack([np.asarray(v) for v in et.logratios(et.default_table(), *(jnp.asarray(p) for p in pts))[:3]], 1)
    claim = np.array([et.table_info()["max_abs_error"][k] for k in et.OUTPUTS])
    err = np.abs(solved - tab)
    assert np.all(err <= claim), (f"table nodes {NODES} differ from a fresh solve by {err.tolist()} (claimed "
                                  f"accuracy {claim.tolist()}): {REBUILD}")


def test_build_records_the_fingerprint(tmp_path, monkeypatch):
    """build() stores the code's fingerprint with the table it writes (here a tiny table with the node solves
    stubbed out: only the bookkeeping is under test), and the file it writes loads."""
    monkeypatch.setattr(et, "solve_points", lambda la, xh, rh, **kw: np.zeros((np.size(la), 3)))
    path = tmp_path / "table.npz"
    info = et.build(degrees=(4, 3, 2), n_check=4, path=path, verbose=False)
    assert info["fingerprint"] == et.element_fingerprint() == et.table_info(path)["fingerprint"]
    assert et.load_element_table(path).coeffs.shape == (3, 4, 3, 2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.npz"]  # no temporary left behind


# ----------------------------------------------------------------------------- steady_state, solved
@pytest.mark.long  # the direct solves at stiff points (~80 s cold): `make examples` (CI); make test compares the table
def test_steady_state_solves_every_point(direct):
    """steady_state returns result 0 at every point, stiffness 80 to 5.9e9 (placed before the tests that need the
    reference, so that the reference's worker finishes while this process compiles and runs these solves)."""
    bad = {name: describe_result(int(ss["result"])) for name, ss in direct.items() if ss["result"] != 0}
    assert not bad, bad


# ----------------------------------------------------------------------------- the points and the reference
def test_points_are_placed(table, refs):
    """Own coefficients hit the requested table coordinates, and stzjax's table_coordinates agree with them
    (relative 1e-12; achieved <= 4.4e-16); every point lies inside the table's domain; the named points have their
    stiffness (1e5, 1e7, 5.9e9)."""
    for name in NAMES:
        co, (_, _, la, xh, r0) = refs[name]["co"], SPECS[name]
        assert abs(math.log10(co.alpha_over_w) - la) < 1e-12 and rel(co.x_hat, xh) < 1e-12, name
        assert rel(co.r0, r0) < 1e-12, name
        t_la, t_xh, t_r0 = table[name]["coords"]
        assert abs(t_la - math.log10(co.alpha_over_w)) < 1e-12, (name, t_la)
        assert rel(t_xh, co.x_hat) < 1e-12 and rel(t_r0, co.r0) < 1e-12, (name, t_xh, t_r0)
        assert et.LOG10_AW[0] <= t_la <= et.LOG10_AW[1] + 1e-12 and 0 < t_xh <= et.TABLE_X_HAT_MAX, name
        assert 0 <= t_r0 <= et.R0_MAX, name
    for name, target in (("stiffness_1e5", 1e5), ("stiffness_1e7", 1e7), ("table_corner", 1e4 * math.cosh(13.99))):
        assert rel(refs[name]["co"].stiffness, target) < 1e-9, (name, refs[name]["co"].stiffness)


def test_reference_linear_limit(orbits):
    """x_hat -> 0, r0 = 0: the reference gives the closed-form linear element (MODEL.md section 3, per unit K:
    modulus0 J' - 1 = x_hat r, modulus0 J'' = x_hat alpha w / (alpha^2 + w^2), m_hat = x_hat alpha / sqrt(alpha^2
    + w^2)) at alpha / w = 0.1 and 30. Relative 1e-9 at x_hat = 1e-5 (achieved: J' - 1 4.6e-11 / 3.3e-11, J''
    3.5e-12 / 4.2e-10, m_hat 1.1e-11 / 3.3e-11; the O(x_hat^2) nonlinearity is ~4e-11)."""
    xh = LINEAR_X_HAT
    for aw in LINEAR_AW:
        orb = orbits(("linear", aw))
        assert rel(orb["int_G_sin"] / math.pi, xh * aw**2 / (1 + aw**2)) < 1e-9, (aw, orb)
        assert rel(-orb["int_G_cos"] / math.pi, xh * aw / (1 + aw**2)) < 1e-9, (aw, orb)
        assert rel(orb["m_hat"], xh * aw / math.sqrt(1 + aw**2)) < 1e-9, (aw, orb)


def test_reference_is_periodic_and_its_two_losses_agree(refs):
    """The reference orbit closes: |m(2 pi) - m(0)| <= 1e-10 (achieved <= 2.3e-11, at the end of the final
    integration, which steps onto the extrema); and its loss, direct (int G cos) and by parts
    (int m cos / (1 - m c)), agrees: relative 2e-6 (achieved 4.6e-7 at table_corner, where the by-parts form
    amplifies m's integration error ~alpha / w; 6.8e-9 at random_2, alpha / w = 8.4e3; <= 3.5e-9 elsewhere)."""
    for name in NAMES:
        obs = refs[name]["obs"]
        assert obs["orbit"]["periodic"] <= 1e-10, (name, obs["orbit"])
        assert rel(obs["tan_delta_by_parts"], obs["tan_delta"]) < 2e-6, (name, obs["tan_delta_by_parts"],
                                                                           obs["tan_delta"])


# ----------------------------------------------------------------------------- (a) steady_state
#: steady_state vs the reference, relative: on 1 - modulus_ratio, on m_hat, on tan_delta, and on the loss measured
#: against the whole compliance change, |d tan_delta| / max(tan_delta, 1 - modulus_ratio) ("loss_vs_compliance").
#: Achieved (1 - modulus_ratio / m_hat / tan_delta / loss_vs_compliance):
#:   stiffness_1e5  (stiffness 1.0e5)  1.8e-11 / 2e-16   / 2.0e-10 / 1.4e-11
#:   stiffness_1e7  (1.0e7)            4.7e-11 / 1e-15   / 9.8e-9  / 7.9e-11
#:   table_corner   (5.9e9)            1.3e-10 / 1e-14   / 2.2e-6  / 1.8e-10
#:   random_0       (3.5e3)            2.0e-12 / 1.3e-14 / 2.2e-10 / 9.9e-12
#:   random_1       (9.5e3)            1.9e-11 / 0       / 1.1e-10 / 5.9e-11
#:   random_2       (2.4e4)            1.9e-11 / 2.1e-13 / 3.2e-7  / 3.3e-11
#:   random_3       (7.8e2, Dopri8)    5.7e-12 / 1.9e-12 / 6.4e-10 / 2.2e-11
#:   random_4       (2.8e4)            2.2e-11 / 1e-16   / 1.6e-10 / 5.9e-11
#:   random_5       (8.1e1, Dopri8)    2.8e-12 / 9.8e-12 / 2.4e-10 / 3.9e-12
#: The tan_delta differences at alpha / w ~ 1e4 (table_corner 2.2e-6, random_2 with alpha / w = 8.4e3: 3.2e-7) are
#: steady_state's: near the quasi-static limit the loss is ~w / alpha of the compliance change and the solve's
#: absolute error on its projections (~rtol 1e-10) is ~1e-10 alpha / w of the loss (the reference's own loss error
#: there is ~5e-8, from a Fourier-collocation solution, offline). Measured against the compliance change every point
#: is <= 1.8e-10.
DIRECT_RTOL = {"one_minus_ratio": 5e-10, "m_hat": 3e-11, "tan_delta": 1e-5, "loss_vs_compliance": 6e-10}


@pytest.mark.long  # shares the direct solves above: `make examples` (CI)
@pytest.mark.parametrize("name", NAMES)
def test_steady_state_matches_reference(name, direct, refs):
    """stzjax.solve.steady_state (defaults: its own solver and form per point) returns result 0 and agrees with the
    reference within DIRECT_RTOL (achieved: the table above)."""
    ss, ref = direct[name], refs[name]["obs"]
    assert ss["result"] == 0, (name, describe_result(int(ss["result"])))
    scale = max(abs(ref["tan_delta"]), ref["one_minus_ratio"])
    errs = {"one_minus_ratio": rel(1.0 - ss["modulus_ratio"], ref["one_minus_ratio"]),
            "m_hat": rel(ss["m_hat"], ref["m_hat"]), "tan_delta": rel(ss["tan_delta"], ref["tan_delta"]),
            "loss_vs_compliance": abs(ss["tan_delta"] - ref["tan_delta"]) / scale}
    for k, e in errs.items():
        assert e < DIRECT_RTOL[k], (name, k, e, DIRECT_RTOL[k])


# ----------------------------------------------------------------------------- (b) the table
#: table vs the reference, absolute on L_c, L_s, L_m and on the softening. Achieved (L_c / L_s / L_m / softening):
#:   stiffness_1e5  1.2e-6 / 1.1e-6 / 5.5e-8 / 6.3e-8      random_1  6.8e-6 / 1.5e-5 / 1.2e-5 / 3.2e-7
#:   stiffness_1e7  3.2e-7 / 2.7e-7 / 3.8e-8 / 7.2e-9      random_2  4.8e-9 / 1.1e-7 / 2.3e-8 / 1.9e-10
#:   table_corner   8.0e-8 / 2.6e-6 / 2.0e-8 / 4.3e-9      random_3  9.3e-7 / 9.3e-7 / 1.9e-8 / 6.8e-8
#:   random_0       8.0e-7 / 1.1e-6 / 2.5e-7 / 5.7e-8      random_4  1.1e-6 / 3.6e-6 / 3.6e-6 / 2.3e-8
#:                                                         random_5  1.5e-7 / 1.8e-7 / 1.0e-9 / 2.8e-9
#: The fit error is largest at small alpha / w and large x_hat (random_1: alpha / w = 0.019, x_hat = 13.8), where
#: it reaches 0.62 / 0.82 / 0.62 of the table's claimed max_abs_error (L_c 1.09e-5, L_s 1.84e-5, L_m 1.94e-5,
#: measured by its build against its own solver at 400 random points): the random points are held to that claim
#: (a tolerance of a few times their achieved worst would exceed it). The named stiff points (the regime the
#: claim was never independently checked in) are held to a few times what they achieve, TABLE_ATOL_STIFF.
TABLE_ATOL_STIFF = {"L_c": 4e-6, "L_s": 8e-6, "L_m": 2e-7}
#: on the softening (mu(f) / mu(0) - 1) at every point: achieved <= 3.2e-7 (random_1), <= 6.3e-8 at the named points
SOFTENING_ATOL = 1e-6


def test_table_matches_reference(table, refs):
    """element_table.steady_state returns result 0 at every point; its L_c, L_s, L_m (element_table.logratios at
    stzjax's coordinates) are within the table's claimed accuracy of the reference (within TABLE_ATOL_STIFF at the
    named points), its softening within SOFTENING_ATOL; and its modulus_ratio, tan_delta and m_hat are those L's
    (relative 1e-12: the observables and the log-ratios are one table)."""
    claim = et.table_info()["max_abs_error"]
    for name in NAMES:
        tb, ref, co = table[name], refs[name]["obs"], refs[name]["co"]
        assert tb["result"] == 0, (name, tb["result"], describe_result(tb["result"]))
        for k in et.OUTPUTS:
            tol = TABLE_ATOL_STIFF[k] if name in NAMED else claim[k]
            e = abs(tb["L"][k] - ref[k])
            assert e < tol, (name, k, e, tol)
        assert abs(tb["softening"] - ref["softening"]) < SOFTENING_ATOL, (name, tb["softening"], ref["softening"])
        jp = 1.0 + co.kappa_f * co.r * math.exp(tb["L"]["L_c"])
        assert rel(1.0 / jp, tb["modulus_ratio"]) < 1e-12, name
        assert rel(co.kappa_f * co.alpha_over_w / (1 + co.alpha_over_w**2) * math.exp(tb["L"]["L_s"]) / jp,
                   tb["tan_delta"]) < 1e-12, name
        assert rel(co.m_lin / math.sqrt(1 + co.m_lin**2) * math.exp(tb["L"]["L_m"]), tb["m_hat"]) < 1e-12, name
