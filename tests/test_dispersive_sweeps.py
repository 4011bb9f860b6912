"""The dispersive sweep generator (stzjax.synthetic.generate_dispersive_sweeps: numpy, apart from the fitting
code) against the project's resonator code, and the two-step route's bias measured on its sweeps (issue 26 item 2):
stzjax.extract fits a line shape whose modulus is constant along the sweep, and these sweeps' modulus is not."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax.extract import fit_sweeps
from stzjax.forward import make_forward, resonance_q_inverse
from stzjax.params import STZParams, reconstructed_condition
from stzjax.resonator import resonance_omega
from stzjax.synthetic import generate_dispersive_sweeps

pytestmark = pytest.mark.xdist_group("test_dispersive_sweeps")


@pytest.fixture(scope="module")
def noise_free():
    return generate_dispersive_sweeps(noise_rel=0.0)


def test_peaks_and_widths_equal_the_resonator_code(noise_free):
    """The generator's noise-free peak frequency and half-power width over it (a bounded Brent search and brentq on its
    own |D(w)|) at every sweep, against the project's resonator code: without the baseline loss, the peak against
    resonator.resonance_omega (Newton on the exact |D|^2); with it, peak and width against
    forward.resonance_q_inverse (the closed form's modulus on the resonator's Chebyshev nodes across the peak)."""
    params, fwd = STZParams(), make_forward("closed")
    q0 = noise_free.metadata["generator"]["qinv0"]
    bare = generate_dispersive_sweeps(noise_rel=0.0, qinv0=0.0)
    # compiled once for all 54 sweeps (every condition's leaves are scalars of one dtype)
    peak = jax.jit(lambda cond, f: resonance_omega(params, cond, f, n_iter=40))
    width = jax.jit(lambda cond, f: resonance_q_inverse(fwd, params, cond, f, qinv0=q0))
    for t, t0 in zip(noise_free.metadata["generator"]["sweeps"], bare.metadata["generator"]["sweeps"]):
        cond = jax.tree.map(lambda v: jnp.asarray(v, dtype=float), reconstructed_condition(
            t["wave"], t["p_MPa"] * 1e6, rho=noise_free.rho, L=noise_free.L))
        f = jnp.asarray(t["f_hat"])
        # achieved max 7.3e-9 (Brent locates a minimum to ~sqrt(eps) of its bracket); tolerance 3e-8
        np.testing.assert_allclose(float(peak(cond, f)) / (2 * np.pi), t0["f_r_Hz"], rtol=3e-8)
        q, w_r, ok = width(cond, f)
        assert bool(ok)
        # achieved max 2.3e-7 in f_r and 2.1e-6 in the width (the nodes' interpolation); tolerances 1e-6 and 1e-5
        np.testing.assert_allclose(float(w_r) / (2 * np.pi), t["f_r_Hz"], rtol=1e-6)
        np.testing.assert_allclose(float(q), t["q_inverse_width"], rtol=1e-5)


def test_peak_strain_is_the_level_f_hat(noise_free):
    """Each sweep's frequencies are centred on its peak, where k u = f_hat (mapping "strain")."""
    truths = noise_free.metadata["generator"]["sweeps"]
    k = np.pi / noise_free.L
    for j, t in enumerate(truths):
        rows = noise_free.sweep_rows(j)
        # the sweep's order is the truths' (drive_level = F rises with f_hat within a condition)
        assert noise_free.wave[rows[0]] == t["wave"] and abs(noise_free.p[rows[0]] / 1e6 - t["p_MPa"]) < 1e-12
        np.testing.assert_allclose(k * noise_free.amplitude[rows].max(), t["f_hat"], rtol=1e-12)


#: The bias check's noise seed. Measured over seeds 0-19 (54 sweeps each): the mean pull of f_r -0.14 (sd 0.12 over
#: seeds, range -0.34 .. +0.04), of Q^-1 -0.04 (sd 0.17, -0.49 .. +0.21); the pulls' spread 1.01 (sd 0.12) and 0.98
#: (sd 0.09); the largest |pull| 2.8 (sd 0.5, up to 4.0) and 2.6 (sd 0.4, up to 3.4); the largest relative error of
#: Q^-1 1.4 % (up to 1.8 %). The bounds below sit >= 3.2 sd of those spreads from the means.
BIAS_SEED = 20221004


def test_two_step_route_per_sweep_bias_is_measured():
    """The resonator line shape's f_r and Q^-1 on dispersive sweeps with 1 % noise, against the generator's truths,
    in units of the fits' own sd: the line shape with a constant modulus is not exact here, and this states by how
    much it is off (the 54 sweeps' mean pull and spread)."""
    sw = generate_dispersive_sweeps(seed=BIAS_SEED)
    fits = fit_sweeps(sw)
    truths = sw.metadata["generator"]["sweeps"]
    f_true = np.array([t["f_r_Hz"] for t in truths])
    q_true = np.array([t["q_inverse_width"] for t in truths])
    pull_f = (fits.f_r - f_true) / fits.sd_f_r
    pull_q = (fits.q_inverse - q_true) / fits.sd_q_inverse
    assert np.all(fits.converged)  # every fit at its optimum (over seeds 0-19: all 1080)
    # achieved at this seed: f_r mean 0.02, sd 1.00, max 2.7; Q^-1 mean 0.19, sd 1.05, max 2.6
    assert abs(pull_f.mean()) < 0.6 and 0.6 < pull_f.std() < 1.5 and np.abs(pull_f).max() < 4.5
    assert abs(pull_q.mean()) < 0.8 and 0.6 < pull_q.std() < 1.5 and np.abs(pull_q).max() < 4.5
    # and the relative error of Q^-1 is small against its value: achieved max 1.4 %
    assert np.max(np.abs(fits.q_inverse / q_true - 1)) < 0.05
