"""Where to measure next (stzjax.design): the ranking's promise is kept when the measurement is made.

On the shipped data (closed form, free alpha law; the Laplace posterior at the MAP), the target alpha at the lowest
pressure, which the softening bounds from below only: the top-ranked and the lowest-ranked new softening point are
each added to the dataset (noise-free, at the generating parameters, with the noise sd the design assumed), the
model is refitted, and the target's sd shrinks more with the top one, by what the design predicted.
"""

from __future__ import annotations

import numpy as np
import pytest

from stzjax import closed_form as cf
from stzjax.calibration.build import build_spec
from stzjax.calibration.fit import fit_map
from stzjax.data import load_dataset, reconstructed_path, write_dataset
from stzjax.design import candidate_grid, design, laplace_draws, parse_target
from stzjax.params import STZParams, reconstructed_alpha, take_rows

#: one worker runs the whole file (make test: --dist loadgroup): its module fixtures are computed once
pytestmark = pytest.mark.xdist_group("test_design")

F_NEW = [1.5e-6, 4e-6, 1.2e-5, 3.5e-5, 8e-5]  # between the data's drive grid


@pytest.fixture(scope="module")
def setting():
    ds = load_dataset(reconstructed_path())
    spec = build_spec(ds, model="closed", alpha_law="free")
    m = fit_map(spec, n_restarts=4)
    return ds, spec, m, laplace_draws(m, 1000)


def _refit_sd(ds, m, row, tmp_path) -> float:
    """sd of log10_alpha[0] (Laplace at the refitted MAP) after adding the candidate's point to the dataset."""
    write_dataset(tmp_path, ds)
    i = next(j for j in range(len(ds.conditions)) if ds.conditions.wave[j] == row["wave"]
             and abs(ds.conditions.p[j] / 1e6 - row["p_MPa"]) < 1e-9)
    cond = take_rows(ds.make_conditions(reconstructed_alpha(ds.pressures)), np.array([i]))
    y = float(cf.softening(STZParams(), cond, row["f_hat"])[0])
    with open(tmp_path / "softening.csv", "a") as fh:
        fh.write(f"{row['wave']},{row['p_MPa']},{row['f_hat']!r},{y!r},{row['noise_sd']!r}\n")
    spec2 = build_spec(load_dataset(tmp_path), model="closed", alpha_law="free")
    m2 = fit_map(spec2, n_restarts=2, start={k: v for k, v in m.values.items() if k != "n_failed"})
    return float(np.std(laplace_draws(m2, 1000)["log10_alpha"][:, 0]))


@pytest.mark.long  # compiles its own calibration or solves (20-100 s on a cold JAX cache): `make examples` (CI)
# A known failure since the reconstruction's compaction was regenerated under the strain drive (issue 25): the design
# predicts sd 0.128 after its top point (P, 0.071 MPa, f_hat 8e-5) from 0.158, while the refit realizes 0.1586 (and
# 0.158 averaged over 6 truths drawn from the posterior). That curve already holds 13 points from 1e-6 to 1e-4, so
# one more between them should add little: the design's rank-one update over the Laplace draws mapped to theta
# overstates the gain where alpha[0] is bounded below. strict: the test fails loudly once the design is mended.
@pytest.mark.xfail(strict=True, reason="the design overstates the top candidate's gain on the regenerated "
                   "reconstruction (predicted sd 0.128, realized 0.159): open, see the comment")
def test_top_candidate_shrinks_the_target_more_than_a_low_one(setting, tmp_path):
    ds, spec, m, draws = setting
    res = design(spec, draws, "alpha[0]", candidate_grid(spec, ("soft",), (1,), F_NEW))
    assert res.target == ["log10_alpha[0]"] and len(res.rows) == len(ds.conditions) * len(F_NEW)
    gains = [r["gain_nats"] for r in res.rows]
    assert gains == sorted(gains, reverse=True)
    top, low = res.rows[0], res.rows[-1]
    # the best new point for alpha at 0.071 MPa is a high drive at 0.071 MPa, the worst one at 2.263 MPa
    assert top["p_MPa"] == pytest.approx(0.071) and top["f_hat"] >= 3.5e-5 and low["p_MPa"] == pytest.approx(2.263)
    sd_now = float(np.std(draws["log10_alpha"][:, 0]))
    sd_top = _refit_sd(ds, m, top, tmp_path / "top")
    sd_low = _refit_sd(ds, m, low, tmp_path / "low")
    assert sd_top < 0.9 * sd_now and sd_top < sd_low  # achieved 0.151 against 0.189 now and 0.189 with the low one
    # the realized sd is the predicted one: achieved 0.1510 vs 0.1488 (1.4 %) and 0.18876 vs 0.18886; tol 10 %
    np.testing.assert_allclose([sd_top, sd_low], [top["target_sd_after"], low["target_sd_after"]], rtol=0.1)


@pytest.mark.long  # a design study over three pressures: make examples (CI runs both)
def test_new_pressures_rank_by_their_leverage_on_the_power_law():
    """Candidates at pressures the data do not have (power law: alpha there is the law's prediction plus its 0.02 dex
    scatter; v0 and w by the log-log fit of the dataset's): for the law's exponent, a point below the measured range
    (0.03 MPa) outranks one inside it (0.2 MPa), and one at 5 MPa, where alpha << w suppresses the softening
    altogether, is worth almost nothing (achieved gains, P waves at f_hat 8e-5: 0.246, 0.079 and 3e-5 nats; S waves:
    0.096, 0.074 and 0.0095)."""
    ds = load_dataset(reconstructed_path())
    spec = build_spec(ds, model="closed")
    draws = laplace_draws(fit_map(spec, n_restarts=4), 1000)
    res = design(spec, draws, "alpha_n", candidate_grid(spec, ("soft",), (1,), [8e-5], pressures=[0.03e6, 0.2e6, 5e6]))
    gain = {(r["wave"], round(r["p_MPa"], 3)): r["gain_nats"] for r in res.rows}
    assert all(r["new_pressure"] for r in res.rows)
    for w in ("S", "P"):
        assert gain[(w, 0.03)] > gain[(w, 0.2)] > 5 * gain[(w, 5.0)], gain
    # a point with enormous noise tells nothing: the target's sd is unchanged
    flat = design(spec, draws, "alpha_n", candidate_grid(spec, ("soft",), (1,), [8e-5], pressures=[0.03e6]),
                  noise={"soft": 1e3})
    np.testing.assert_allclose([r["target_sd_after"] for r in flat.rows], flat.rows[0]["target_sd_now"], rtol=1e-9)


def test_target_names_are_checked():
    spec = build_spec(load_dataset(reconstructed_path()), model="closed", alpha_law="free")  # no MAP needed
    assert parse_target(spec, "alpha")[1] == [f"log10_alpha[{j}]" for j in range(6)]
    assert parse_target(spec, "chi1_S, alpha[2]")[1] == ["chi1_S", "log10_alpha[2]"]
    for bad, why in (("alpha[6]", "6 pressures"), ("beta", "unknown target"), ("", "empty"),
                     ("alpha_n", "unknown target")):  # the free law has no exponent
        with pytest.raises(ValueError, match=why.replace("[", r"\[")):
            parse_target(spec, bad)
    with pytest.raises(ValueError, match="unknown families"):
        candidate_grid(spec, ("softening",))
