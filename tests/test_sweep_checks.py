"""Sweeps the single-mode resonance fit cannot measure are errors that name the sweep (stzjax.data.sweeps:
sweep_shape_problem, drive_order_problem), on resonance curves written here (a damped single-mode resonance in
numpy) and on the shipped sweeps, edited."""

from __future__ import annotations

import numpy as np
import pytest

from stzjax.data import DataError, load_sweeps, sweeps_path, write_sweeps
from stzjax.data import sweeps as S
from stzjax.extract import extract_dataset

F0 = 1000.0


def resonance(f, q_inverse=0.05, f0=F0):
    """|A| of a damped single-mode resonance (peak ~1 / q_inverse)."""
    r = np.asarray(f) / f0
    return 1.0 / np.hypot(1.0 - r**2, r * q_inverse)


def grid(n=41, lo=0.85, hi=1.15):
    return np.linspace(lo, hi, n) * F0


def test_a_single_resonance_passes_and_the_shipped_sweeps_pass_with_room():
    f = grid()
    assert S.sweep_shape_problem(f, resonance(f)) is None
    sw = load_sweeps(sweeps_path())
    band, edge, step = [], [], []
    for j in range(sw.n_sweeps):
        a = sw.amplitude[sw.sweep_rows(j)]
        band.append(np.sum(a >= S.HALF_POWER * a.max()))
        edge.append(max(a[0], a[-1]) / a.max())
        step.append(np.max(np.abs(np.diff(a))) / a.max())
    # measured: 9-11 points in the band (limit 5), edges <= 0.27 of the peak (limit 0.71), steps <= 0.105 (limit 0.4)
    assert min(band) >= S.MIN_POINTS_IN_BAND + 3 and max(edge) < 0.5 * S.HALF_POWER
    assert max(step) < 0.5 * S.FOLD_JUMP_SHARE


@pytest.mark.parametrize("case,column,words", [
    ("peak_at_edge", "f_Hz", "at an edge"),
    ("band_outside", "f_Hz", "half-power level"),
    ("coarse", "f_Hz", "frequencies lie inside its half-power band"),
    ("fold", "amplitude", "a fold"),
    ("two_peaks", "amplitude", "two peaks"),
])
def test_each_bad_shape_is_named(case, column, words):
    f = grid()
    a = resonance(f)
    if case == "peak_at_edge":
        f = grid(lo=0.85, hi=0.99)
        a = resonance(f)
    elif case == "band_outside":
        f = grid(lo=0.99, hi=1.15)  # the low side of the band is cut off
        a = resonance(f)
    elif case == "coarse":
        f = grid(n=11)
        a = resonance(f)
    elif case == "fold":
        a = np.where(f > 1.01 * F0, 0.3 * a, a)  # a softening resonance past its fold drops at once
    elif case == "two_peaks":
        f = grid(n=121, hi=1.2)
        a = resonance(f, 0.03) + 0.8 * resonance(f, 0.03, f0=1.12 * F0)  # a second mode in the window
    got = S.sweep_shape_problem(f, a)
    assert got is not None and words in got[0] and got[2] == column, got
    # the offending point is where the text says: the peak, the edge, the jump's upper side or the second peak
    i = got[1]
    if case == "fold":
        assert f[i - 1] <= 1.01 * F0 < f[i]
    elif case == "two_peaks":
        assert abs(f[i] - 1.12 * F0) <= f[1] - f[0]


def test_weak_noise_and_a_shallow_shoulder_are_not_flagged():
    """1 % noise on a resonance, and a second maximum without a dip (a shoulder), are one resonance."""
    rng = np.random.default_rng(3)
    f = grid()
    for _ in range(50):
        assert S.sweep_shape_problem(f, resonance(f) * (1 + 0.01 * rng.standard_normal(f.size))) is None
    shoulder = resonance(f) + 0.2 * resonance(f, q_inverse=0.3, f0=1.03 * F0)
    assert S.sweep_shape_problem(f, shoulder) is None


def _edited(tmp_path, edit):
    sw = load_sweeps(sweeps_path())
    write_sweeps(tmp_path, sw)
    path = tmp_path / "resonance.csv"
    lines = path.read_text().splitlines()
    lines = edit(lines)
    path.write_text("\n".join(lines) + "\n")
    return tmp_path


def test_a_bad_sweep_in_a_file_is_named_by_file_column_and_row(tmp_path):
    """The first sweep's rows above its peak removed: the error names resonance.csv, f_Hz, the peak's data row and
    the sweep; the other 53 sweeps are not listed."""
    sw = load_sweeps(sweeps_path())
    rows = sw.sweep_rows(0)
    k = rows[int(np.argmax(sw.amplitude[rows]))]
    drop = {int(i) + 2 for i in rows if i > k}  # file lines (header at 1)
    folder = _edited(tmp_path, lambda lines: [ln for n, ln in enumerate(lines, 1) if n not in drop])
    with pytest.raises(DataError) as e:
        load_sweeps(folder)
    wave, p, level = sw.sweep_key(0)
    assert e.value.column == "f_Hz" and e.value.row == k + 1 and e.value.file.endswith("resonance.csv")
    assert f"wave {wave}" in str(e.value) and "at an edge" in str(e.value) and len(e.value.problems) == 1


def test_swapped_drive_levels_are_named(tmp_path):
    """Two drive levels of one condition exchanged in the file: the higher level's peak is then below the lower's."""
    sw = load_sweeps(sweeps_path())
    wave, p, lo = sw.sweep_key(0)
    _, _, hi = sw.sweep_key(1)
    assert sw.sweep_key(1)[:2] == (wave, p) and hi > lo

    def swap(lines):
        out = [lines[0]]
        for ln in lines[1:]:
            c = ln.split(",")
            if c[0] == wave and float(c[2]) in (lo, hi):
                c[2] = repr(hi if float(c[2]) == lo else lo)
            out.append(",".join(c))
        return out

    with pytest.raises(DataError) as e:
        load_sweeps(_edited(tmp_path, swap))
    assert e.value.column == "drive_level" and "peak rises with its drive" in str(e.value)


def test_sweeps_made_in_memory_are_checked_before_the_fit(tmp_path):
    sw = load_sweeps(sweeps_path())
    rows = sw.sweep_rows(2)
    amp = np.array(sw.amplitude)
    amp[rows[len(rows) // 2:]] *= 0.3  # a fold in sweep 2
    bad = S.Sweeps(None, sw.metadata, sw.wave, sw.p, sw.drive_level, sw.f_hz, amp, sw.sigma, sw.sweep,
                   sw.amplitude_unit, sw.L, sw.rho)
    with pytest.raises(DataError, match="a fold") as e:
        extract_dataset(bad, tmp_path / "out", figures=False)
    assert e.value.column == "amplitude_m" and not (tmp_path / "out").exists()


def test_up_and_down_sweeps_that_disagree_are_hysteresis():
    """Both directions in one sweep: agreeing within noise they are one resonance (every point kept); a down sweep
    that stays on the upper branch past the up sweep's jump (a fold's hysteresis) is named."""
    f = grid()
    rng = np.random.default_rng(5)
    up = resonance(f) * (1 + 0.01 * rng.standard_normal(f.size))
    down = resonance(f) * (1 + 0.01 * rng.standard_normal(f.size))
    ff, aa = np.concatenate([f, f]), np.concatenate([up, down])
    dd, ss = np.array(["up"] * f.size + ["down"] * f.size), 0.01 * aa
    order = np.argsort(ff, kind="stable")
    assert S.hysteresis_problem(ff[order], aa[order], ss[order], dd[order]) is None
    assert S.sweep_shape_problem(ff[order], aa[order]) is None
    lagging = resonance(f, f0=0.97 * F0) * (1 + 0.01 * rng.standard_normal(f.size))  # the other branch
    aa = np.concatenate([up, lagging])
    got = S.hysteresis_problem(ff[order], aa[order], 0.01 * aa[order], dd[order])
    assert got is not None and "hysteresis" in got[0] and got[2] == "amplitude"


def test_directions_round_trip_and_a_bad_one_is_named(tmp_path):
    sw = load_sweeps(sweeps_path())
    rows = sw.sweep_rows(0)
    down = np.array(sw.direction, dtype="<U4")
    down[:] = "up"
    # sweep 0 swept down as well: the same frequencies, amplitudes 0.5 % apart (within its 1 % sigma)
    extra = {name: np.concatenate([getattr(sw, name), getattr(sw, name)[rows]]) for name in
             ("wave", "p", "drive_level", "f_hz", "sigma", "sweep")}
    amp = np.concatenate([sw.amplitude, sw.amplitude[rows] * 1.005])
    direction = np.concatenate([down, np.full(len(rows), "down")])
    both = S.Sweeps(None, sw.metadata, extra["wave"], extra["p"], extra["drive_level"], extra["f_hz"], amp,
                    extra["sigma"], extra["sweep"], sw.amplitude_unit, sw.L, sw.rho, direction)
    write_sweeps(tmp_path, both)
    back = load_sweeps(tmp_path)
    assert len(back.f_hz) == len(sw.f_hz) + len(rows) and set(back.direction) == {"up", "down"}
    assert np.sum(back.sweep == 0) == 2 * len(rows)  # one sweep, both directions
    path = tmp_path / "resonance.csv"
    lines = path.read_text().splitlines()
    lines[3] = lines[3].rsplit(",", 1)[0] + ",sideways"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as e:
        load_sweeps(tmp_path)
    assert e.value.column == "direction" and e.value.row == 3 and "sideways" in str(e.value)
