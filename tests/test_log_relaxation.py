"""Log-like compaction in time (issue 27 item 4): a series made by a Nowak-type inverse-log compaction law, written
here in numpy and sharing nothing with the chi law but the steps' asymptotes, is described within its noise by the
chi law with a spread of time scales over the pack's regions (the verdict passes), while the single-rate law fails
its verdict on the same data."""

from __future__ import annotations

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stzjax import closed_form as cf
from stzjax.calibration import CalibrationConfig
from stzjax.calibration.run import run_calibration
from stzjax.data import load_dataset, write_dataset
from stzjax.synthetic import generate_synthetic

from helpers import TRUTH_PARAMS, truth_alpha

pytestmark = pytest.mark.xdist_group("test_log_relaxation")

PRESSURES = (0.071e6, 0.141e6, 0.566e6)
#: the series: S waves at 0.141 MPa, two steps of drive held 1e3 s each, 24 rows a step (its start and 23
#: log-spaced from 1 s), the Nowak law's B and tau0 (s), noise 4 % of the last step's asymptote
LEVELS = (1e-5, 2e-5)
HOLD_S = 1e3
NOWAK_B, NOWAK_TAU0 = 0.3, 0.3
NOISE_SHARE = 0.04


def nowak_series(asymptotes):
    """(t, f, dV) of the staircase: in step k, dV = D_k + (dV_start - D_k) / (1 + B ln(1 + s / tau0)), s the time
    since the step (Nowak et al. 1998's inverse-log law for density under tapping, in volume), D_k its asymptote."""
    t, f, y, start = [], [], [], 0.0
    for k, (fk, dk) in enumerate(zip(LEVELS, asymptotes)):
        s = np.concatenate([[0.0], np.geomspace(1.0, 0.999 * HOLD_S, 23)])
        v = dk + (start - dk) / (1.0 + NOWAK_B * np.log1p(s / NOWAK_TAU0))
        start = v[-1]
        t += list(k * HOLD_S + s)
        f += [fk] * s.size
        y += list(v)
    return np.array(t), np.array(f), np.array(y)


@pytest.fixture(scope="module")
def nowak_dataset(tmp_path_factory):
    """Steady curves of a synthetic material (not the paper's values) and the Nowak series at one condition, written
    as a user's folder (compaction_time.csv by hand); the steps' asymptotes are the material's steady compaction
    (Eq. 11 at chi(f)), which its compaction.csv also samples."""
    ds = generate_synthetic(TRUTH_PARAMS, pressures_Pa=PRESSURES, alpha_of_p=truth_alpha, seed=11)
    row = [i for i in range(len(ds.conditions)) if ds.conditions.wave[i] == "S" and ds.conditions.p[i] == 0.141e6][0]
    cond = jax.tree.map(lambda x: x[row], ds.make_conditions(truth_alpha(ds.pressures)))
    asymptotes = np.asarray(cf.compaction(TRUTH_PARAMS, cond, jnp.asarray(LEVELS)))
    t, f, y = nowak_series(asymptotes)
    sd = NOISE_SHARE * abs(asymptotes[-1])
    y = y + sd * np.random.default_rng(27).standard_normal(y.size)
    folder = tmp_path_factory.mktemp("nowak") / "data"
    write_dataset(folder, ds)
    with open(folder / "compaction_time.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["wave", "p_MPa", "t_s", "f_hat", "dV_rel", "sigma"])
        for a, b, c in zip(t, f, y):
            w.writerow(["S", "0.141", f"{a:.12g}", f"{b:.12g}", f"{c:.12g}", f"{sd:.6g}"])
    return load_dataset(folder)


def _calibrate(ds, out, rate_spread):
    """A closed-form calibration, the chains and MAP shortened as test_compaction_time's (2 x (1000 + 400))."""
    cfg = CalibrationConfig(n_curve_draws=50, rate_spread=rate_spread).replace(
        num_warmup=1000, num_samples=400, num_chains=2, n_restarts=4, map_steps=300)
    return run_calibration(ds, cfg, out_dir=out)


@pytest.mark.long  # two NUTS calibrations: `make examples` (CI)
def test_spread_law_describes_a_log_like_series_and_the_single_rate_law_does_not(nowak_dataset, tmp_path):
    spread = _calibrate(nowak_dataset, tmp_path / "spread", True)
    z = np.asarray(spread.fit.residuals["compaction_time"])
    # statistical (seeds fixed, a CPU's floating-point order moves the draws): measured max |z| 2.59; the verdict's
    # rule (4 sd, 3 points) passes with room
    assert spread.fit.ok, spread.fit.verdict()
    assert spread.diagnostics.ok, spread.diagnostics.failures
    assert np.max(np.abs(z)) < 3.5, np.round(z, 2)
    w = np.asarray(spread.nuts.samples["log10_rate_spread"]).reshape(-1)
    # the series needs a wide spread: measured 7.40 [6.47, 7.95] decades (median, 94 %); one time scale is far outside
    assert np.quantile(w, 0.03) > 2.0, np.quantile(w, [0.03, 0.5, 0.97])
    report = (tmp_path / "spread" / "report.md").read_text()
    assert "log-slope" in report

    single = _calibrate(nowak_dataset, tmp_path / "single", False)
    zs = np.asarray(single.fit.residuals["compaction_time"])
    # measured max |z| 8.34, 20 points beyond 4 sd: the single-rate law makes each step's change within ~1.3 decades
    assert not single.fit.ok
    assert any("compaction_time" in f for f in single.fit.failures), single.fit.failures
    assert np.max(np.abs(zs)) > 6.0
    # the spread is worth its one parameter: the MAP's log density rises by 485 nats (measured; the spread's prior
    # costs 2.1)
    assert spread.map.log_density - single.map.log_density > 50.0
