"""The nonlinear element's periodic steady state, tabulated: the forward model calibration can afford.

Why a table
-----------
Stress-driven, the element's m equation depends on three numbers only (element.py):
a = 2 pi alpha / w, x_hat = Omega s_hat / chi and r0 = s_hat / s0 (= 2 modulus0 f / p with s0 = 0.5 p:
set by the data alone, r0 <= 0.45 on the shipped points). The plastic strain is
K = kappa / x_hat times a functional of m. So every observable of the steady state is

    1 + qc / pi = 1 + kappa r exp(L_c),     m_hat = m_scale exp(L_m),     r = alpha^2 / (alpha^2 + w^2),

with L_c, L_m (and L_s for the loss) functions of (log10 alpha/w, x_hat, r0) alone: L = 0 is the closed
form (the linear element), m_scale = m_lin / sqrt(1 + m_lin^2). A direct solve costs 1-30 ms per point
and a vmapped batch runs as long as its stiffest member (benchmarks/bench_calibration.py: 7.4 s for one
log-density gradient over the 176 shipped points); NUTS needs ~1e5 of them. The table is evaluated in
microseconds, is smooth (its gradient is exact for the interpolant) and is checked against direct solves.

The table
---------
L_k = s * T_k(t_a, t_x, t_r), s = x_hat / TABLE_X_HAT_MAX (L vanishes at x_hat = 0 like x_hat (r0 + x_hat), so
the closed form is recovered exactly at f -> 0), T_k a tensor Chebyshev series in the affine maps
t_a of log10 alpha/w on LOG10_AW, t_x of x_hat on [0, TABLE_X_HAT_MAX], t_r of r0 on [0, R0_MAX], fitted at the
Chebyshev-Gauss nodes from direct solves (element.deviation_vector_field with stzjax.orbit.shoot, rtol 1e-10).
Domain: alpha/w in [1e-2, 1e4], x_hat <= 14, r0 <= 0.75 (the stress stays below 3/4 of the yield
scale s0: at r0 -> 1 the factor 1 - m s / s0 can vanish and the element leaves its subyield model).
Above alpha/w = 1e4 the element is quasi-static and the value at 1e4 is used (the table stores how much
the last decade changed). Outside the domain the point's result is Result.OUTSIDE_TABLE: inference turns
it into a rejected proposal, like a failed solve.

Strain amplitude (the forward model's default drive, stzjax.choices.DRIVES): strain_steady_state evaluates the table
at the stress whose first-harmonic strain is f, a Newton root per point. It is not the strain-controlled element
(gamma = f sin(w t)): the two differ in their harmonics, by up to ~1 noise sd in softening and 10-16 % in Q^-1 at
f = 1e-4 (benchmarks/results/drive_convention.json).

Build with `python -m stzjax.element_table` (minutes; writes element_table.npz next to this file,
with its accuracy against direct solves at random points of the domain).

Staleness: the build records element_fingerprint() in table_info()["fingerprint"]: a sha256 of the node vector field's
values at fixed inputs and of the build settings (degrees, domain, node solvers and their settings). When the
code's fingerprint differs from the stored one, the table no longer matches the code that made it: rebuild
(tests/test_independent_element.py checks this, and recomputes a few nodes).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import closed_form as cf
from .artefacts import FINGERPRINT_DIGITS, fingerprint_of
from .files import write_atomic
from .element import (TWO_PI, X_CLIP, ElementArgs, compress_amplitude, deviation_m, deviation_vector_field,
                      saturated_scale)
from .params import Condition, STZParams, take_rows
from .orbit import DEFAULT_MAX_STEPS_PERIOD, SolverConfig, shoot
from .jit import compiled
from .results import Result, SolveError, first_failure
from .solve import regime_config

ELEMENT_TABLE_PATH = Path(__file__).with_name("element_table.npz")
LOG10_AW = (-2.0, 4.0)
TABLE_X_HAT_MAX = 14.0
R0_MAX = 0.75
#: Chebyshev degrees + 1 in (log10 alpha/w, x_hat, r0).
DEGREES = (48, 40, 10)
OUTPUTS = ("L_c", "L_s", "L_m")
#: Above this stiffness (alpha cosh(x_hat) / w) the table's nodes are solved with Kvaerno5.
NODE_STIFF_THRESHOLD = 100.0
NODE_RTOL = 1e-10


# ----------------------------------------------------------------------------- direct solve


def node_solver(regime: str, rtol: float = NODE_RTOL):
    """(solver, controller) for the deviation-form element: the one solver policy of stzjax.solve
    (solve.regime_config) at rtol, atol 1e-2 rtol. Its stiff Chord root finder runs at 10 rtol:
    at the controller's own tolerance it cannot converge near stiffness 1e6 (rounding), and every step is
    rejected."""
    c = regime_config(SolverConfig(rtol=rtol, atol=1e-2 * rtol), regime)
    return c.solver, c.controller


def solve_logratios(log10_aw, x_hat, r0, config: SolverConfig):
    """Direct steady state of the nondimensional element: (L_c, L_s, L_m, result code, steps).

    config: the SolverConfig of the solves (node_config: the node solver of the regime), passed whole; its adjoint
    is reverse mode (diffrax.RecursiveCheckpointAdjoint) whatever it says.

    L_c = log(I_c / I_c_lin), L_s = log(I_s / I_s_lin), L_m = log(m_hat / m_scale) (module docstring),
    scalar inputs (vmap for batches), x_hat > 0. I_lin: the linear element's projections,
    I_c_lin = a x_hat pi a / (a^2 + 4 pi^2), I_s_lin = a x_hat 2 pi^2 / (a^2 + 4 pi^2)."""
    a = TWO_PI * 10.0**log10_aw
    m_ph = 1j * x_hat * a / (a - 1j * TWO_PI)  # linear m phasor at drive sin(2 pi tau) (element.linear_phasors)
    args = ElementArgs(a=a, x_hat=x_hat, K=jnp.ones_like(a), r0=r0, m_scale=saturated_scale(jnp.abs(m_ph)))
    m0 = compress_amplitude(m_ph)  # Newton start: the linear orbit's m(0), amplitude compressed to tanh
    config = config.replace(adjoint=dfx.RecursiveCheckpointAdjoint())
    out = shoot(deviation_vector_field(), args, jnp.stack([-m0 / args.m_scale]), 2, deviation_m, config)
    ic, is_ = 2.0 * out.y_half[1], 2.0 * out.y_half[2]
    den = a**2 + TWO_PI**2
    vals = jnp.stack([ic / (a * x_hat * math.pi * a / den), is_ / (a * x_hat * 2 * math.pi**2 / den), out.ext])
    ok = (out.code == Result.OK) & jnp.all(vals > 0)
    logs = jnp.where(ok, jnp.log(jnp.where(ok, vals, 1.0)), 0.0)
    code = jnp.where(ok, Result.OK, first_failure(out.code, jnp.asarray(Result.NONFINITE)))
    return logs[0], logs[1], logs[2], code, out.stats[0]


def _solve_nodes(la, xh, rh, regime):
    config = node_config(regime)
    return jax.vmap(lambda *z: solve_logratios(*z, config))(la, xh, rh)


def node_config(regime: str, rtol: float = NODE_RTOL) -> SolverConfig:
    """The SolverConfig of the table's node solves: node_solver's solver and controller, DEFAULT_MAX_STEPS_PERIOD."""
    solver, controller = node_solver(regime, rtol)
    return SolverConfig(solver=solver, controller=controller, max_steps=DEFAULT_MAX_STEPS_PERIOD)


def node_stiffness(log10_aw, x_hat):
    """element.stiffness_ratio in table coordinates (numpy)."""
    return 10.0 ** np.asarray(log10_aw) * np.cosh(np.minimum(np.asarray(x_hat), X_CLIP))


def solve_points(log10_aw, x_hat, r0, batch: int = 128, verbose: bool = False) -> np.ndarray:
    """Direct (L_c, L_s, L_m) at many points, shape (n, 3); batches of similar stiffness, each on its
    solver. Raises SolveError naming the points whose solve failed."""
    la, xh, rh = (np.asarray(v, float).ravel() for v in (log10_aw, x_hat, r0))
    stiff = node_stiffness(la, xh)
    order = np.argsort(stiff)
    out = np.zeros((la.size, 3))
    codes = np.zeros(la.size, int)
    t0 = time.time()
    for start in range(0, la.size, batch):
        idx = order[start:start + batch]
        n = idx.size
        pad = np.concatenate([idx, np.full(batch - n, idx[-1])])  # static shapes: one compile per solver
        regime = "stiff" if stiff[idx].max() > NODE_STIFF_THRESHOLD else "nonstiff"
        lc, ls, lm, code, _ = compiled(_solve_nodes, regime=regime)(jnp.asarray(la[pad]), jnp.asarray(xh[pad]),
                                                                    jnp.asarray(rh[pad]))
        out[idx] = np.stack([np.asarray(lc), np.asarray(ls), np.asarray(lm)], axis=1)[:n]
        codes[idx] = np.asarray(code)[:n]
        if verbose:
            print(f"  {start + n}/{la.size} points, stiffness <= {stiff[idx].max():.3g}, {time.time() - t0:.0f} s",
                  flush=True)
    bad = np.nonzero(codes)[0]
    if bad.size:
        lines = [f"log10(alpha/w)={la[i]:.4g} x_hat={xh[i]:.4g} r0={rh[i]:.4g}: code {codes[i]}" for i in bad[:10]]
        raise SolveError(f"{bad.size} element solves failed:\n  " + "\n  ".join(lines))
    return out


# ----------------------------------------------------------------------------- Chebyshev table
def chebyshev_nodes(n: int) -> np.ndarray:
    """Chebyshev-Gauss nodes cos(pi (j + 1/2) / n), j = 0..n-1 (interior: x_hat = 0 is never solved)."""
    return np.cos(np.pi * (np.arange(n) + 0.5) / n)


def _to_t(v, lo, hi):
    return 2.0 * (v - lo) / (hi - lo) - 1.0


def _from_t(t, lo, hi):
    return lo + 0.5 * (t + 1.0) * (hi - lo)


def node_grid(degrees=DEGREES):
    """Physical coordinates (log10 alpha/w, x_hat, r0) of the tensor grid of nodes, each (Na, Nx, Nr)."""
    ta, tx, tr = (chebyshev_nodes(n) for n in degrees)
    la = _from_t(ta, *LOG10_AW)
    xh = _from_t(tx, 0.0, TABLE_X_HAT_MAX)
    rh = _from_t(tr, 0.0, R0_MAX)
    return np.meshgrid(la, xh, rh, indexing="ij")


def chebyshev_coefficients(values: np.ndarray) -> np.ndarray:
    """Tensor Chebyshev coefficients from values at the Gauss nodes (last three axes), by the discrete
    cosine transform along each axis."""
    c = np.asarray(values, float)
    for axis in (-3, -2, -1):
        n = c.shape[axis]
        j = np.arange(n)
        M = np.cos(np.pi * np.outer(j, j + 0.5) / n) * (2.0 / n)
        M[0] *= 0.5
        c = np.moveaxis(np.tensordot(M, np.moveaxis(c, axis, 0), axes=(1, 0)), 0, axis)
    return c


def _cheb_basis(t, n: int) -> Array:
    """T_0..T_{n-1} at t, shape t.shape + (n,) (three-term recurrence: smooth, differentiable at |t| = 1).
    A lax.scan, not an unrolled loop: XLA on CPU ran the unrolled recurrence and its stack 3-4x slower."""
    t = jnp.asarray(t)

    def step(carry, _):
        prev, cur = carry
        return (cur, 2.0 * t * cur - prev), prev

    _, out = jax.lax.scan(step, (jnp.ones_like(t), t), None, length=n)
    return jnp.moveaxis(out, 0, -1)


class ElementTable(eqx.Module):
    """Chebyshev coefficients (3, Na, Nx, Nr) of T_c, T_s, T_m (module docstring), float64."""

    coeffs: Array | np.ndarray


def load_element_table(path=ELEMENT_TABLE_PATH) -> ElementTable:
    """The table at path; coeffs stay a numpy array (a constant under jit: a cached jax array created inside
    a trace would leak the tracer)."""
    with np.load(path) as z:
        return ElementTable(coeffs=np.asarray(z["coeffs"], dtype=float))


def table_info(path=ELEMENT_TABLE_PATH) -> dict:
    """The build record stored with the table (degrees, domain, node tolerance, measured accuracy, time, and the
    element_fingerprint() of the code that built it)."""
    with np.load(path) as z:
        return json.loads(str(z["info"]))


@functools.cache
def default_table() -> ElementTable:
    """The shipped table, loaded once."""
    return load_element_table()


def logratios(table: ElementTable, log10_aw, x_hat, r0, group=None):
    """(L_c, L_s, L_m, inside) from the table. Outside the domain the inputs are clamped (values finite,
    gradients zero there) and inside is False; alpha/w above 1e4 counts as inside (clamped: the
    quasi-static limit, stored as last_decade_change in table_info()).

    group=None: the inputs broadcast together. group: (n,) int array giving the group (experimental
    condition) of each point; then log10_aw has one value per group, shape (k,), and x_hat, r0 have shape
    (n,). With a group vector known at trace time (numpy: the calibration's), the alpha/w series is contracted
    once per group and each group's points, static slices, contract the rest (_grouped_series: Na = 48 times
    fewer multiplications; a gather of per-group partial sums instead of static slices had made the gradient
    slower, by its scatter). benchmarks/wall_time.py times the calibration this serves. A group vector traced
    inside jit takes the per-point series (the same values to rounding: tests/test_element_table.py)."""
    la_groups = jnp.asarray(log10_aw, dtype=float)
    la = la_groups if group is None else la_groups[jnp.asarray(group)]
    la, x_hat, r0 = jnp.broadcast_arrays(la, jnp.asarray(x_hat, dtype=float), jnp.asarray(r0, dtype=float))
    segments = _segments(group, la_groups, x_hat.shape)
    inside = (la >= LOG10_AW[0]) & (x_hat <= TABLE_X_HAT_MAX) & (r0 >= 0.0) & (r0 <= R0_MAX)
    s = jnp.clip(x_hat, 0.0, TABLE_X_HAT_MAX) / TABLE_X_HAT_MAX
    na, nx, nr = table.coeffs.shape[1:]
    Bx = _cheb_basis(2.0 * s - 1.0, nx)
    Br = _cheb_basis(jnp.clip(_to_t(r0, 0.0, R0_MAX), -1.0, 1.0), nr)
    if segments is None:
        Ba = _cheb_basis(jnp.clip(_to_t(la, *LOG10_AW), -1.0, 1.0), na)
        T = jnp.einsum("kijl,...i,...j,...l->...k", table.coeffs, Ba, Bx, Br)
    else:
        T = _grouped_series(table.coeffs, la_groups, Bx, Br, *segments)
    L = s[..., None] * T
    return L[..., 0], L[..., 1], L[..., 2], inside


def _segments(group, la_groups, point_shape):
    """(order, starts, inverse order) of a group vector known at trace time (numpy, not a tracer) with one alpha/w
    per group (la_groups of shape (k,)) and one point per entry (point_shape == (n,)); None otherwise (then the
    per-point series is used)."""
    if group is None or jnp.ndim(la_groups) != 1:
        return None
    try:
        g = np.asarray(group)
    except jax.errors.TracerArrayConversionError:  # a group vector computed inside jit
        return None
    if g.ndim != 1 or g.size == 0 or tuple(point_shape) != g.shape:
        return None
    counts = np.bincount(g, minlength=int(np.shape(la_groups)[0]))
    starts = np.concatenate([[0], np.cumsum(counts)])
    if np.all(np.diff(g) >= 0):
        return None, starts, None  # already sorted by group: no permutation
    order = np.argsort(g, kind="stable")
    return order, starts, np.argsort(order)


def _grouped_series(coeffs, la_groups, Bx, Br, order, starts, inverse):
    """T (n, 3) of points grouped by condition: the alpha/w series is contracted once per group (the points of a
    group share alpha/w), then each group's points contract the (3, Nx, Nr) remainder. ~Na = 48 times fewer
    multiplications than the per-point series, and no gather of per-group partial sums inside the gradient (the
    groups are static slices of the points sorted by group, at trace time). The leading axes of Bx, Br must be the
    points' (one batch axis: vmap adds its own outside)."""
    na = coeffs.shape[1]
    Ba = _cheb_basis(jnp.clip(_to_t(la_groups, *LOG10_AW), -1.0, 1.0), na)  # (k, Na)
    per_group = jnp.einsum("kijl,gi->gkjl", coeffs, Ba)  # (k, 3, Nx, Nr)
    if order is not None:
        Bx, Br = Bx[order], Br[order]
    parts = [jnp.einsum("kjl,nj,nl->nk", per_group[g], Bx[a:b], Br[a:b])
             for g, (a, b) in enumerate(zip(starts[:-1], starts[1:])) if b > a]
    T = jnp.concatenate(parts, axis=0)
    return T if inverse is None else T[inverse]


def table_coordinates(params: STZParams, cond: Condition, f):
    """(log10 alpha/w, x_hat, r0 = s_hat / s0) of the element at drive f."""
    r0 = cf.stress_amplitude(cond, f) / (params.s0_over_p * cond.p)
    return jnp.log10(cond.alpha / cond.omega), cf.x_hat(params, cond, f, drive="stress"), r0


class TableSteadyState(eqx.Module):
    """Steady-state observables from the table; shapes broadcast of (cond, f).

    modulus_ratio: mu/mu0 (= 1 / (1 + qc / pi)); softening: mu(f)/mu(0) - 1; tan_delta; m_hat;
    x_hat: Omega s_hat / chi of the stress amplitude the element was driven with;
    result: 0 inside the table's domain, Result.OUTSIDE_TABLE outside (values there are clamped, finite);
    strain_steady_state also Result.NO_DRIVE_ROOT where no unique stress amplitude gives the strain.
    """

    modulus_ratio: Array
    softening: Array
    tan_delta: Array
    m_hat: Array
    x_hat: Array
    result: Array


def _compliance(table, params, pts, la_groups, chi, u, group):
    """modulus0 (J', J'') and L_m, inside of the stress-driven element at stress amplitude u modulus0 and
    compactivity chi (per point), from the table."""
    a, w = pts.alpha, pts.omega
    xh = cf.omega_stz(params, pts) * pts.modulus0 * u / chi
    lc, ls, lm, inside = logratios(table, la_groups, xh, u * pts.modulus0 / (params.s0_over_p * pts.p), group)
    k = cf.kappa_of_chi(params, pts, chi)
    jp = 1.0 + k * (a**2 / (a**2 + w**2)) * jnp.exp(lc)  # modulus0 J' = 1 + qc / pi
    jpp = k * (a * w / (a**2 + w**2)) * jnp.exp(ls)  # modulus0 J'' = qs / pi
    return jp, jpp, lc, lm, xh, inside


def _table_state(table, params, pts, la_groups, f, u, group, code=None) -> TableSteadyState:
    """The observables at stress amplitude u modulus0 and compactivity chi(f) (per point)."""
    a, w = pts.alpha, pts.omega
    chi = cf.chi(params, pts, f)
    jp, jpp, lc, lm, xh, inside = _compliance(table, params, pts, la_groups, chi, u, group)
    r = a**2 / (a**2 + w**2)
    k0, kf = cf.kappa(params, pts, 0.0), cf.kappa_of_chi(params, pts, chi)
    m_hat = saturated_scale(a * xh / jnp.sqrt(a**2 + w**2)) * jnp.exp(lm)
    out = jnp.where(inside, Result.OK, Result.OUTSIDE_TABLE).astype(jnp.int32)
    return TableSteadyState(
        modulus_ratio=1.0 / jp,
        softening=r * (k0 - kf * jnp.exp(lc)) / jp,  # (1 + k0 r) / jp - 1 without the cancellation
        tan_delta=jpp / jp,
        m_hat=m_hat,
        x_hat=xh,
        result=out if code is None else jnp.where(out == Result.OK, code, out).astype(jnp.int32),
    )


def steady_state(params: STZParams, cond: Condition, f, table: ElementTable | None = None,
                 group=None) -> TableSteadyState:
    """The nonlinear stress-driven element's steady state at (cond, f), stress amplitude modulus0 f, from the table
    (jit/vmap/grad safe).

    group: optional (n,) int array; then cond holds one row per group (shape (k,)) and f one value per
    point (shape (n,)), point i belonging to condition group[i] (logratios: cheaper for many points)."""
    table = default_table() if table is None else table
    f = jnp.asarray(f, dtype=float)
    pts = take_rows(cond, group)
    return _table_state(table, params, pts, jnp.log10(cond.alpha / cond.omega), f, f, group)


#: Newton iterations of strain_steady_state's root (from the linear stress: converged to 1e-13 in 3-4 where the
#: strain rises steeply with the stress; the rest are margin), and its acceptance
STRAIN_ROOT_ITERATIONS = 8
STRAIN_ROOT_RTOL = 1e-10
#: d ln(strain) / d ln(stress) below this counts as a fold: the strain barely rises with the stress there, so the
#: stress of a measured strain is not unique (or not well defined)
STRAIN_ROOT_MIN_SLOPE = 0.05


def strain_steady_state(params: STZParams, cond: Condition, f, table: ElementTable | None = None,
                        group=None) -> TableSteadyState:
    """The nonlinear element driven so that its first-harmonic strain amplitude is f, from the table: what the
    forward model's table element evaluates under the default strain drive (benchmarks/drive_convention.py measures
    it against the strain-controlled element). The stress-driven element at compactivity chi(f) and the stress amplitude s_hat whose first
    harmonic strain s_hat |J_1(s_hat)| is f, a scalar Newton root per point (exact table derivatives, started from
    the linear s_hat = |mu*| f). Its gradient is the implicit function theorem's: the iterations are gradient-
    stopped and one last Newton step carries the derivative, exact at the root.

    result: Result.OUTSIDE_TABLE where the root's stress lies outside the table's domain; Result.NO_DRIVE_ROOT where
    Newton did not converge to STRAIN_ROOT_RTOL or d ln(strain) / d ln(stress) < STRAIN_ROOT_MIN_SLOPE at the root
    (a fold: no unique stress for this strain). Shapes and group as steady_state; x_hat is Omega s_hat / chi."""
    table = default_table() if table is None else table
    f = jnp.asarray(f, dtype=float)
    pts = take_rows(cond, group)
    la_groups = jnp.log10(cond.alpha / cond.omega)
    chi = cf.chi(params, pts, f)
    f_b = jnp.broadcast_to(f, jnp.broadcast_shapes(f.shape, jnp.shape(chi)))

    def strain(u, params):
        jp, jpp, *_ = _compliance(table, params, pts, la_groups, cf.chi(params, pts, f_b), u, group)
        return u * jnp.sqrt(jp**2 + jpp**2)  # first-harmonic strain amplitude at stress u modulus0

    def newton(u, params):
        g, dg = jax.jvp(lambda v: strain(v, params), (u,), (jnp.ones_like(u),))  # points are independent
        return u - (g - f_b) / dg, g, dg

    p_sg = jax.lax.stop_gradient(params)
    u = jax.lax.stop_gradient(cf.stress_amplitude_for_strain(params, pts, f_b, chi) / pts.modulus0)
    # a loop, not unrolled: the iterations' graph (a jvp through the table each) is traced and compiled once
    u = jax.lax.fori_loop(0, STRAIN_ROOT_ITERATIONS, lambda _, v: jnp.maximum(newton(v, p_sg)[0], 0.0), u)
    u = jax.lax.stop_gradient(u)
    u_root, g, dg = newton(u, params)  # the implicit function theorem's derivative, exact at the root
    slope = jax.lax.stop_gradient(dg * u / jnp.maximum(g, 1e-300))
    converged = jnp.abs(jax.lax.stop_gradient(g) - f_b) <= STRAIN_ROOT_RTOL * f_b + 1e-300
    code = jnp.where(converged & ((slope >= STRAIN_ROOT_MIN_SLOPE) | (f_b == 0.0)), Result.OK, Result.NO_DRIVE_ROOT)
    return _table_state(table, params, pts, la_groups, f_b, u_root, group, code)


# ----------------------------------------------------------------------------- staleness fingerprint
#: Inputs of the fingerprint's vector-field evaluations (a Weyl sequence: fixed, no RNG whose stream could change).
FINGERPRINT_POINTS = 48


def _settings_of(obj):
    """A JSON-able description of a solver / controller / config object: its type name and, recursively, its
    dataclass fields (numbers, strings and None as they are, functions by name)."""
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, (tuple, list)):
        return [_settings_of(v) for v in obj]
    if dataclasses.is_dataclass(obj):
        return {"type": type(obj).__name__,
                **{f.name: _settings_of(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if callable(obj):
        return getattr(obj, "__qualname__", type(obj).__name__)
    if np.ndim(obj) == 0 and np.issubdtype(np.asarray(obj).dtype, np.number):
        return float(obj)  # a scalar array or numpy number (a non-numeric scalar falls through to its type name)
    return type(obj).__name__


def build_settings() -> dict:
    """The settings that, with the vector field, determine the table's coefficients (hashed by element_fingerprint())."""
    return {
        "degrees": list(DEGREES), "log10_alpha_over_omega": list(LOG10_AW), "x_hat_max": TABLE_X_HAT_MAX,
        "r0_max": R0_MAX, "outputs": list(OUTPUTS), "node_rtol": NODE_RTOL,
        "node_stiff_threshold": NODE_STIFF_THRESHOLD, "x_clip": X_CLIP, "max_steps": DEFAULT_MAX_STEPS_PERIOD,
        "node_solvers": {regime: _settings_of(node_solver(regime)) for regime in ("nonstiff", "stiff")},
        "shooting": _settings_of(SolverConfig()),
    }


def _fingerprint_inputs(n: int = FINGERPRINT_POINTS):
    """(log10 alpha/w, x_hat, r0, tau, m) at n fixed points spread over the domain: fractional parts of
    k sqrt(p) for the primes p = 2, 3, 5, 7, 11 (exact in IEEE float64, the same on every machine)."""
    k = np.arange(1, n + 1, dtype=float)
    u = [np.mod(k * math.sqrt(p), 1.0) for p in (2.0, 3.0, 5.0, 7.0, 11.0)]
    return (_from_t(2.0 * u[0] - 1.0, *LOG10_AW), TABLE_X_HAT_MAX * (0.02 + 0.98 * u[1]), R0_MAX * u[2], u[3],
            1.98 * u[4] - 0.99)


def _fingerprint_values(la, xh, rh, tau, m):
    """The vector-field values element_fingerprint() hashes (one flat array)."""
    a = TWO_PI * 10.0**la
    m_scale = saturated_scale(jnp.abs(1j * xh * a / (a - 1j * TWO_PI)))  # as solve_logratios
    args = ElementArgs(a=a, x_hat=xh, K=jnp.ones_like(a), r0=rh, m_scale=m_scale)
    x = jnp.clip(xh * jnp.sin(TWO_PI * tau), -X_CLIP, X_CLIP)
    y = jnp.stack([(jnp.tanh(x) - m) / m_scale, jnp.zeros_like(m), jnp.zeros_like(m)], axis=1)
    axes = ElementArgs(a=0, x_hat=0, K=0, r0=0, m_scale=0)
    dy = jax.vmap(deviation_vector_field(), in_axes=(0, 0, axes))(tau, y, args)
    obs = jax.vmap(deviation_m, in_axes=(0, 0, axes))(tau, y, args)
    return jnp.concatenate([dy.ravel(), obs.ravel(), m_scale.ravel()])


def element_fingerprint() -> str:
    """sha256 (hex) of the node vector field evaluated at fixed inputs and of build_settings().

    The vector field is element.deviation_vector_field (and element.deviation_m) with the coefficients the node
    solves use (solve_logratios: a = 2 pi alpha / w, K = 1, m_scale of the linear amplitude), at the
    _fingerprint_inputs (m in (-0.99, 0.99) sets the state d = (tanh x - m) / m_scale), each value rounded to
    FINGERPRINT_DIGITS significant digits. build() stores it in table_info()["fingerprint"]; a difference means
    the table was built by other code: rebuild with `python -m stzjax.element_table`."""
    # jitted afresh per call (a new closure: jax's jit cache, keyed by the function, would keep the first trace of
    # the vector field)
    vals = np.asarray(jax.jit(lambda *z: _fingerprint_values(*z))(*(jnp.asarray(v) for v in _fingerprint_inputs())))
    return fingerprint_of(vals, "vector_field", FINGERPRINT_DIGITS, settings=build_settings())


def _save_table(path, coeffs: np.ndarray, info: dict) -> None:
    """Write the table atomically (stzjax.files.write_atomic: a reader never sees a half-written table)."""
    def write(tmp):
        with open(tmp, "wb") as fh:  # a file object: np.savez would append ".npz" to the temporary's name
            np.savez_compressed(fh, coeffs=coeffs, info=json.dumps(info))

    write_atomic(path, write)


# ----------------------------------------------------------------------------- build
def random_points(n: int, seed: int = 0):
    """n uniform random points of the domain (log10 alpha/w, x_hat, r0)."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(*LOG10_AW, n), rng.uniform(1e-3, TABLE_X_HAT_MAX, n), rng.uniform(0.0, R0_MAX, n))


def build(degrees=DEGREES, n_check: int = 256, path=ELEMENT_TABLE_PATH, verbose: bool = True) -> dict:
    """Solve the nodes, fit the coefficients, measure the error at n_check random points, save (with the code's
    element_fingerprint(), written atomically)."""
    t0 = time.time()
    code_fingerprint = element_fingerprint()
    la, xh, rh = node_grid(degrees)
    if verbose:
        print(f"solving {la.size} nodes {degrees} ...", flush=True)
    L = solve_points(la, xh, rh, verbose=verbose).reshape(la.shape + (3,))
    s = xh / TABLE_X_HAT_MAX
    coeffs = chebyshev_coefficients(np.moveaxis(L / s[..., None], -1, 0))
    t_nodes = time.time() - t0
    table = ElementTable(coeffs=coeffs)
    pts = random_points(n_check, seed=1)
    ref = solve_points(*pts)
    got = np.stack([np.asarray(v) for v in logratios(table, *(jnp.asarray(p) for p in pts))[:3]], axis=1)
    err = np.abs(got - ref)
    # quasi-static clamp: how much L still changes over the last decade of alpha/w, at the table's top
    top = solve_points(np.full(16, LOG10_AW[1] - 1.0), np.linspace(0.5, TABLE_X_HAT_MAX, 16), np.full(16, 0.3))
    top_end = np.stack([np.asarray(v) for v in logratios(table, jnp.full(16, LOG10_AW[1]),
                                                         jnp.linspace(0.5, TABLE_X_HAT_MAX, 16), jnp.full(16, 0.3))[:3]], 1)
    info = dict(
        degrees=list(degrees), log10_alpha_over_omega=list(LOG10_AW), x_hat_max=TABLE_X_HAT_MAX, r0_max=R0_MAX,
        node_rtol=NODE_RTOL, n_nodes=int(la.size), node_seconds=round(t_nodes, 1),
        n_check=n_check, max_abs_error=dict(zip(OUTPUTS, err.max(axis=0).round(12).tolist())),
        median_abs_error=dict(zip(OUTPUTS, np.median(err, axis=0).round(12).tolist())),
        last_decade_change=dict(zip(OUTPUTS, np.abs(top_end - top).max(axis=0).round(12).tolist())),
        built=time.strftime("%Y-%m-%d"), seconds=round(time.time() - t0, 1), fingerprint=code_fingerprint,
    )
    _save_table(path, coeffs, info)
    if verbose:
        print(json.dumps(info, indent=1))
    return info


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="Build the nonlinear element's steady-state table.")
    ap.add_argument("--degrees", type=int, nargs=3, default=list(DEGREES), metavar=("NA", "NX", "NR"))
    ap.add_argument("--check", type=int, default=256, help="random points to measure the table's error at")
    ap.add_argument("--out", default=str(ELEMENT_TABLE_PATH))
    a = ap.parse_args()
    from .runtime import configure

    configure()  # this process is ours: float64 (stzjax.runtime), else every element solve raises PrecisionError
    build(tuple(a.degrees), a.check, a.out)


__all__ = [
    "ElementTable", "LOG10_AW", "R0_MAX", "ELEMENT_TABLE_PATH", "TableSteadyState", "TABLE_X_HAT_MAX", "build",
    "default_table", "element_fingerprint", "load_element_table", "logratios", "solve_points", "steady_state",
    "strain_steady_state",
    "table_info",
]
