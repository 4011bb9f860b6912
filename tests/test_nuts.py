"""NUTS chains across CPU devices (calibration.nuts): the device request before jax starts, and parallel (pmap)
chains sampling the same posterior as vectorized ones."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from stzjax.calibration import build_spec, fit_map
from stzjax.calibration.nuts import HOST_DEVICE_FLAG, request_host_devices, run_nuts
from stzjax.calibration.priors import GLOBAL_SITES
from stzjax.data import load_dataset, reconstructed_path

PROBE = ("from stzjax.calibration.nuts import request_host_devices as r; import os, jax; "
         "print(r(3), jax.device_count(), os.environ.get('XLA_FLAGS', ''))")


def _probe(xla_flags=None):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    made, count, *flags = out.stdout.split(maxsplit=2)
    return made, int(count), " ".join(flags).strip()


def test_request_host_devices_before_jax_starts_and_never_overrides(monkeypatch):
    # in a fresh process jax then makes the devices asked for
    made, count, flags = _probe()
    assert (made, count) == ("True", 3) and flags == f"{HOST_DEVICE_FLAG}=3"
    # the flag's composition, here as if jax had not started yet (the probe above shows jax reads it):
    from jax._src import xla_bridge

    monkeypatch.setattr(xla_bridge, "backends_are_initialized", lambda: False)
    # a device count the user already set wins
    monkeypatch.setenv("XLA_FLAGS", f"{HOST_DEVICE_FLAG}=2")
    assert request_host_devices(3) is False and os.environ["XLA_FLAGS"] == f"{HOST_DEVICE_FLAG}=2"
    # other flags are kept
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert request_host_devices(3) is True
    assert os.environ["XLA_FLAGS"] == f"--xla_cpu_enable_fast_math=false {HOST_DEVICE_FLAG}=3"
    monkeypatch.undo()
    # in this process jax has started: no request, XLA_FLAGS untouched
    jax.numpy.ones(1).block_until_ready()
    before = os.environ.get("XLA_FLAGS")
    assert request_host_devices(8) is False and os.environ.get("XLA_FLAGS") == before


@pytest.mark.long  # two 4-chain NUTS runs (~20 s): `make examples` (CI), not `make test`
@pytest.mark.skipif(jax.device_count() < 2, reason="needs >= 2 devices (tests/conftest.py asks for 4 CPU devices)")
def test_parallel_and_vectorized_chains_sample_the_same_posterior():
    """The shipped closed-form calibration, 2 chains x (300 + 300) each way: every global parameter's posterior
    mean agrees within 4 combined Monte Carlo standard errors (the draws themselves differ: rounding is amplified
    along NUTS trajectories), and the sds within 15 %."""
    from numpyro.diagnostics import effective_sample_size

    spec = build_spec(load_dataset(reconstructed_path()), "closed", alpha_law="power")
    m = fit_map(spec, n_restarts=4, seed=0)
    runs = {method: run_nuts(spec, init=m, num_warmup=300, num_samples=300, num_chains=2, seed=1,
                             chain_method=method) for method in ("parallel", "vectorized")}
    assert runs["parallel"].chain_method == "parallel" and runs["vectorized"].chain_method == "vectorized"
    for r in runs.values():
        assert r.n_divergent == 0
    # Statistical (seeds fixed, but the two chain methods and a CPU's floating-point order move the draws, so the
    # bands are Monte Carlo ones, not tightened): achieved worst mean difference 1.03 combined MCSE (chi0; bound 4),
    # worst sd difference 7.2 % (log10_p0; bound 15 %)
    for k in GLOBAL_SITES:
        a, b = (runs[method].samples[k] for method in ("parallel", "vectorized"))
        mcse = [np.std(x) / np.sqrt(float(effective_sample_size(x))) for x in (a, b)]
        assert abs(a.mean() - b.mean()) <= 4.0 * np.hypot(*mcse), (k, a.mean(), b.mean(), mcse)
        assert np.std(a) == pytest.approx(np.std(b), rel=0.15), k


@pytest.mark.long  # three 2-chain NUTS runs on the shipped closed form (~30 s): `make examples` (CI)
def test_low_ess_continues_the_chains():
    """run_nuts's low-ESS remedy on the shipped closed-form calibration with 60 draws per chain: with a target the
    budget can reach, every chain is continued (at most num_samples draws at a time, max_extensions times), the
    result holds the pooled draws and says so; with a target it cannot reach, nothing is continued and the notes say
    why; with max_extensions=0 nothing is continued."""
    from stzjax.calibration.nuts import min_ess
    from stzjax.calibration.spec import sampled_names

    spec = build_spec(load_dataset(reconstructed_path()), "closed", alpha_law="power")
    m = fit_map(spec, n_restarts=4, seed=0)
    short = dict(num_warmup=200, num_samples=60, num_chains=2, seed=1, chain_method="vectorized")
    r0 = run_nuts(spec, init=m, max_extensions=0, **short)
    assert r0.n_extensions == 0 and r0.samples["chi0"].shape == (2, 60)
    low = min(min_ess(r0.samples, sampled_names(spec)))
    # one continuation of 60 draws doubles the draws: a target of 1.5x today's ESS is within reach
    r = run_nuts(spec, init=m, max_extensions=1, ess_target=int(1.5 * low), **short)
    assert r.n_extensions == 1
    assert r.samples["chi0"].shape == (2, 120) and r.extra["diverging"].shape == (2, 120)
    assert any("continued by 60 draws" in n for n in r.notes), r.notes
    # the same seed: the first 60 draws are the same run, the continuation only appends
    np.testing.assert_array_equal(r.samples["chi0"][:, :60], r0.samples["chi0"])
    # out of reach: 3x today's ESS from one doubling
    far = run_nuts(spec, init=m, max_extensions=1, ess_target=int(3 * low) + 1, **short)
    assert far.n_extensions == 0 and far.samples["chi0"].shape == (2, 60)
    assert any("not continued" in n for n in far.notes), far.notes


@pytest.mark.long  # two 2-chain NUTS runs on the shipped closed form (~20 s): `make examples` (CI)
def test_divergence_remedy_continues_the_chains_with_the_first_runs_metric(monkeypatch):
    """run_nuts's divergence remedy. Never taken (DIVERGENT_SHARE above every share): the first run draws its probe
    (PROBE_SHARE of num_samples) and is continued to num_samples draws. Forced (DIVERGENT_SHARE below every share):
    the first run stops after its probe, since the remedy would run whatever the rest gave; the chains run again at
    REMEDY_TARGET_ACCEPT with the probe's pooled draw covariance as their mass matrix, kept fixed (the final states
    carry it to rounding), the step size adapted again over the remedy's short warm-up (smaller steps than at 0.9),
    num_samples new draws replacing the first run's, and the notes say all of it."""
    import stzjax.calibration.nuts as nuts

    spec = build_spec(load_dataset(reconstructed_path()), "closed", alpha_law="power")
    m = fit_map(spec, n_restarts=4, seed=0)
    short = dict(num_warmup=200, num_samples=400, num_chains=2, seed=1, chain_method="vectorized", max_extensions=0)
    probe = max(nuts.PROBE_MIN, round(nuts.PROBE_SHARE * 400))
    assert probe < 400
    monkeypatch.setattr(nuts, "DIVERGENT_SHARE", 1.0)
    first = run_nuts(spec, init=m, **short)
    assert first.samples["chi0"].shape == (2, 400) and not any("run again" in n for n in first.notes), first.notes
    monkeypatch.setattr(nuts, "DIVERGENT_SHARE", -1.0)
    r = run_nuts(spec, init=m, **short)
    # the same seed: both first runs draw the same probe (first.mcmc holds it); the remedy's metric is its covariance
    z_probe = np.asarray(first.mcmc.get_samples(group_by_chain=True))
    assert z_probe.shape[1] == probe
    expected = nuts.pooled_inverse_mass(z_probe, dense=True)
    final = np.asarray(r.mcmc.last_state.adapt_state.inverse_mass_matrix)
    assert final.shape == (2, *expected.shape)
    for c in range(2):
        np.testing.assert_allclose(final[c], expected, rtol=1e-10, atol=1e-14)
    warm = max(nuts.REMEDY_MIN_WARMUP, round(nuts.REMEDY_WARMUP_SHARE * 200))
    assert any(f"in the first {probe} draws per chain" in n and "continued from its last draw" in n
               and f"{warm} warm-up draws" in n for n in r.notes), r.notes
    assert any("the rerun is kept" in n or "the first run is kept" in n for n in r.notes), r.notes
    assert r.samples["chi0"].shape == (2, 400) and r.extra["diverging"].shape == (2, 400)
    if any("the rerun is kept" in n for n in r.notes):
        steps, steps_first = ([h["step_size"] for h in x.health] for x in (r, first))
        # dual averaging at 0.99 against 0.9 (measured at seeds 1-3 with 100 draws: 0.13 .. 0.16 against 0.44 .. 0.60)
        assert max(steps) < min(steps_first), (steps, steps_first)
        assert not np.array_equal(r.samples["chi0"], first.samples["chi0"])
