"""The strain-driven nonlinear element in deviation form (element.strain_deviation_vector_field), the form
solve.steady_state takes for a strain-driven stiff solve (form="auto" on an implicit solver).

Where the standard strain-driven form fails (max_steps past stiffness alpha cosh(x_hat) / w ~ 2e4 at rtol 1e-10), an
independent reference is the element's quasi-static limit, alpha / w -> infinity: m = tanh(x_hat sigma) at every
instant, so with g = gpl / f and dg = K dm / (1 - m r0 sigma) the stress follows the strain on one curve,
  sigma + g(sigma) = sin(2 pi tau),   g(sigma) = K int_0^sigma x_hat sech^2(x_hat s) / (1 - tanh(x_hat s) r0 s) ds,
the loop has no area, and the modulus ratio is the first harmonic 2 int_0^1 sigma sin(2 pi tau) dtau. Computed here
with scipy quad and brentq from the coefficients of tests/independent_element.py (written from the model card). The
finite-alpha solve differs from the limit by O((w / alpha)^2) in the modulus and m_hat, and its tan delta is
O(w / alpha): both scalings are asserted, so the comparison is not only a tolerance.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from stzjax.params import STZParams, reconstructed_condition
from stzjax.results import Result
from stzjax.solve import default_controller, default_solver, steady_state

import independent_element as ie  # tests/ is on pytest's pythonpath (pyproject.toml)

P = STZParams()
RTOL = 1e-10
STIFF = dict(solver=default_solver("stiff", RTOL), controller=default_controller("stiff", RTOL, 1e-12))

#: (alpha / w, f) at S, 0.141 MPa: x_hat 0.24-19.5, stiffness 1e3 to 1.4e12 (the standard form fails from 1.7e4)
AW = (1e3, 1e4)
FS = (1e-5, 1e-4, 3e-4, 1e-3)
POINTS = [(aw, f) for aw in AW for f in FS]


def condition(aw: float):
    base = reconstructed_condition("S", 0.141e6)
    return eqx.tree_at(lambda c: c.alpha, base, base.omega * aw)


def stack(conds):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *conds)


@functools.cache
def batch(form: str):
    """One compiled, vmapped solve of the strain-driven element on the stiff solver (one shape: 8 points)."""
    return jax.jit(jax.vmap(lambda c, f: steady_state(P, c, f, kind="nonlinear", drive="strain", form=form, **STIFF)))


def quasi_static(co) -> tuple[float, float]:
    """(modulus ratio, m_hat) of the strain-driven element at alpha / w -> infinity (module docstring)."""
    xh, r0, K = co.x_hat, co.r0, co.K
    dg = lambda s: K * xh / math.cosh(min(xh * s, 700.0)) ** 2 / (1.0 - math.tanh(xh * s) * r0 * s)  # noqa: E731
    F = lambda s: s + quad(dg, 0.0, s, epsabs=1e-15, epsrel=1e-13, limit=200)[0]  # noqa: E731
    sig = lambda t: brentq(lambda s: F(s) - math.sin(2 * math.pi * t), 0.0, 1.0, xtol=1e-15, rtol=1e-15)  # noqa: E731
    ratio = 8.0 * quad(lambda t: sig(t) * math.sin(2 * math.pi * t), 0.0, 0.25, epsabs=1e-14, epsrel=1e-12,
                       limit=200)[0]
    return ratio, math.tanh(xh * sig(0.25))


@pytest.fixture(scope="module")
def deviation_solves():
    cond = stack([condition(aw) for aw, _ in POINTS])
    return batch("deviation")(cond, jnp.array([f for _, f in POINTS]))


@pytest.mark.long  # its own compile (~45 s cold); no forward model evaluates the strain drive yet: `make examples` (CI)
def test_stiff_strain_drive_tends_to_its_quasi_static_limit(deviation_solves):
    ss = deviation_solves
    assert np.all(np.asarray(ss.result) == Result.OK), np.asarray(ss.result)
    ref = np.array([quasi_static(ie.coefficients(P, condition(aw), f)) for aw, f in POINTS])
    ratio_err = np.asarray(ss.modulus_ratio) / ref[:, 0] - 1.0
    m_err = np.asarray(ss.m_hat) / ref[:, 1] - 1.0
    n = len(FS)
    # achieved at alpha / w = 1e4: ratio <= 1.4e-9, m_hat <= 4.3e-9 relative; tol 2e-8 (4.6x)
    assert np.all(np.abs(ratio_err[n:]) < 2e-8) and np.all(np.abs(m_err[n:]) < 2e-8), (ratio_err, m_err)
    # the differences are the finite-alpha correction, O((w / alpha)^2): 10x less lag, 100x less difference
    # (achieved 95.7-101.7 in the modulus ratio at every f; m_hat saturates to rounding past x_hat ~ 6, so its ratio
    # is taken where its difference is above 1e-11: 99.99, 100.06)
    scale = ratio_err[:n] / ratio_err[n:]
    assert np.all((scale > 70) & (scale < 140)), scale
    big = np.abs(m_err[n:]) > 1e-11
    assert big.sum() >= 2 and np.all((m_err[:n][big] / m_err[n:][big] > 70) & (m_err[:n][big] / m_err[n:][big] < 140))
    # the loss is first order in w / alpha: tan delta x alpha / w the same at both (achieved <= 4.6e-5 relative, at
    # the largest x_hat; tol 5e-4)
    td = np.asarray(ss.tan_delta).reshape(len(AW), n) * np.array(AW)[:, None]
    assert np.all(np.abs(td[0] / td[1] - 1.0) < 5e-4), td


@pytest.mark.long  # a second compile (the standard form on the stiff solver, ~25 s cold): `make examples` (CI)
def test_deviation_form_equals_the_standard_form_where_both_solve():
    # stiffness 1 to 1e3 (x_hat 0.24-1.95), where the standard form also solves at rtol 1e-10
    pts = [(1.0, 1e-5), (1.0, 3e-5), (1.0, 1e-4), (1.0, 3e-4), (100.0, 1e-5), (100.0, 3e-5), (100.0, 1e-4),
           (1e3, 1e-5)]
    cond, f = stack([condition(aw) for aw, _ in pts]), jnp.array([fi for _, fi in pts])
    dev, std = batch("deviation")(cond, f), batch("standard")(cond, f)
    assert np.all(np.asarray(dev.result) == Result.OK) and np.all(np.asarray(std.result) == Result.OK)
    for name, tol in (("modulus_ratio", 1e-10), ("m_hat", 5e-10), ("tan_delta", 3e-7), ("dissipation", 3e-7)):
        a, b = np.asarray(getattr(dev, name)), np.asarray(getattr(std, name))
        # achieved (measured 2026-12-24): ratio <= 1.4e-11, m_hat <= 5.3e-11, tan delta and dissipation <= 4.7e-8;
        # tolerances 6-9x those
        assert np.all(np.abs(a / b - 1.0) < tol), (name, a / b - 1.0)
