"""Raw resonance sweeps: a folder of `resonance.csv` + `metadata.json` (`load_sweeps`, `write_sweeps`); the
synthetic sweep generator lives apart, in stzjax.synthetic (`generate_sweeps`).

    resonance.csv   wave, p_MPa, drive_level, f_Hz, amplitude_<unit>[, sigma][, direction]
    metadata.json   L_mm, rho_kg_per_m3, grain_diameter_mm, provenance, synthetic, generator, drive_mapping

One sweep is the rows of one (wave, p_MPa, drive_level): amplitude against the swept drive frequency f_Hz at a fixed
drive (Fig. 1(b)). The amplitude column carries its unit in its name: `amplitude_m` (displacement at the sample's
free end, m) or any other `amplitude_<unit>` (e.g. `amplitude_V`, a sensor voltage). `sigma` is the amplitude's
one-sd error, in the same unit (empty: fitted from the residuals). `direction` (optional): "up" or "down", the
direction the frequency was swept in (empty: not recorded); a sweep may hold both, each frequency once per direction.

drive_mapping (metadata.json) says how a sweep's drive becomes the model's f_hat:
    {"kind": "strain"}                              f_hat = pi u_peak / L (the paper's measured strain amplitude,
                                                    u_peak the fitted peak displacement): needs amplitude_m
    {"kind": "constant", "f_hat_per_drive_level": c[, "sd_dex": s]}   f_hat = c * drive_level (a per-setup
                                                    calibration constant; with sd_dex > 0 known to s decades only:
                                                    the calibration then fits the common factor, log10 ~ N(0, s))

Every problem is named by file, column and data row, as in stzjax.data.read.

A sweep the single-mode resonance fit cannot measure is an error that names it (sweep_problems, applied by
load_sweeps and by stzjax.extract to sweeps made in memory), never a silent fit:
- its peak at an edge of the swept window, or the half-power band (amplitude >= peak / sqrt 2) not inside the
  window on both sides: the width, so Q^-1, is not measured (sweep wider);
- fewer than MIN_POINTS_IN_BAND frequencies inside the half-power band (sweep finer);
- two peaks: a second local maximum of at least SECOND_PEAK_SHARE of the peak, separated from it by a dip below
  DIP_SHARE of the smaller (two modes, or a mode split);
- up and down sweeps of one drive level that differ by more than HYSTERESIS_SHARE of the peak plus 3 sd at a
  frequency (the down sweep interpolated onto the up sweep's frequencies): hysteresis, a fold;
- a fold: two neighbouring frequencies whose amplitudes differ by more than FOLD_JUMP_SHARE of the peak. With
  MIN_POINTS_IN_BAND points in the band the steepest step of a single resonance is ~0.19 of its peak, so a larger
  one is a jump (a nonlinear resonance past its fold, hysteretic between up and down sweeps), which the
  single-mode model with a fixed modulus along the sweep cannot represent;
- within a condition (wave, p), a sweep at a higher drive_level whose peak amplitude lies below the previous
  level's by more than DRIVE_PEAK_SLACK of it plus 3 sd (mislabelled or mixed-up drive levels: a resonance's peak
  rises with its drive).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np


from ..params import WAVES
from .containers import DataError, Problems, frozen
from .read import check_metadata, parse_number, parse_pressure, parse_wave, read_table, read_utf8
from .text import fmt_float, m_from_mm, mpa_text

__all__ = ["DIRECTIONS", "DRIVE_MAPPINGS", "RESONANCE_FILE", "SWEEP_METADATA_FILE", "Sweeps", "drive_order_problem",
           "hysteresis_problem", "load_sweeps", "sweep_problems", "sweep_shape_problem", "sweeps_from_rows",
           "write_sweeps"]

RESONANCE_FILE = "resonance.csv"
SWEEP_METADATA_FILE = "metadata.json"
DRIVE_MAPPINGS = ("strain", "constant")
#: Plausible drive frequencies, Hz: a value outside is almost surely in the wrong unit (kHz, rad/s).
F_HZ_RANGE = (1.0, 1e8)
MIN_POINTS_PER_SWEEP = 5
#: The shape checks (module docstring). The shipped sweeps: 9-11 points in the band, edges <= 0.27 of the peak,
#: steepest step 0.105 of the peak.
MIN_POINTS_IN_BAND = 5
HALF_POWER = 1.0 / math.sqrt(2.0)
SECOND_PEAK_SHARE = 0.5
DIP_SHARE = 0.7
FOLD_JUMP_SHARE = 0.4
DRIVE_PEAK_SLACK = 0.02
HYSTERESIS_SHARE = 0.1
DIRECTIONS = ("up", "down")
#: the column the shape checks name for the amplitude; sweep_problems puts the file's amplitude_<unit> in its place
_AMPLITUDE = "amplitude"


@dataclasses.dataclass(frozen=True, eq=False)
class Sweeps:
    """Resonance sweeps, n rows sorted by (wave S|P, p, drive_level, f_Hz); SI units.

    wave (n,) str; p (n,) Pa; drive_level (n,) the drive in the source's units; f_hz (n,) drive frequency, Hz;
    amplitude (n,) in `amplitude_unit`; sigma (n,) its one-sd error (NaN: none given); sweep (n,) int, the index of
    the row's sweep (one per (wave, p, drive_level), numbered in sorted order). L, rho: as Dataset (m, kg/m^3).
    direction (n,) str: "up", "down" or "" (not recorded; the default).
    metadata: metadata.json as loaded; drive_mapping its "drive_mapping" object.
    """

    path: pathlib.Path | None
    metadata: dict
    wave: np.ndarray
    p: np.ndarray
    drive_level: np.ndarray
    f_hz: np.ndarray
    amplitude: np.ndarray
    sigma: np.ndarray
    sweep: np.ndarray
    amplitude_unit: str
    L: float
    rho: float
    direction: np.ndarray | None = None

    def __post_init__(self):
        if self.direction is None:
            object.__setattr__(self, "direction", frozen(np.full(len(self.f_hz), ""), "<U4"))

    @property
    def n_sweeps(self) -> int:
        return int(self.sweep.max()) + 1 if len(self.sweep) else 0

    @property
    def drive_mapping(self) -> dict:
        return self.metadata["drive_mapping"]

    def sweep_rows(self, j: int) -> np.ndarray:
        """Row indices of sweep j, in frequency order."""
        return np.nonzero(self.sweep == j)[0]

    def sweep_key(self, j: int) -> tuple[str, float, float]:
        """(wave, p [Pa], drive_level) of sweep j."""
        i = self.sweep_rows(j)[0]
        return str(self.wave[i]), float(self.p[i]), float(self.drive_level[i])

    def __repr__(self) -> str:
        return (f"Sweeps(path={str(self.path)!r}, sweeps={self.n_sweeps}, rows={len(self.f_hz)}, amplitude unit "
                f"{self.amplitude_unit!r}, drive mapping {self.drive_mapping.get('kind')!r}, "
                f"synthetic={self.metadata.get('synthetic')!r})")


def _check_mapping(meta: dict, file: str, unit: str) -> None:
    m = meta.get("drive_mapping")
    if not isinstance(m, dict) or m.get("kind") not in DRIVE_MAPPINGS:
        raise DataError(f"{file}: 'drive_mapping' must be an object with \"kind\" one of {list(DRIVE_MAPPINGS)} "
                        f"(e.g. {{\"kind\": \"strain\"}}: f_hat = pi u_peak / L), got {m!r}", file=file,
                        column="drive_mapping")
    if m["kind"] == "strain" and unit != "m":
        raise DataError(f"{file}: drive_mapping 'strain' (f_hat = pi u_peak / L) needs the amplitude as a displacement "
                        f"in metres (column amplitude_m), but {RESONANCE_FILE} has amplitude_{unit}; use "
                        "{\"kind\": \"constant\", \"f_hat_per_drive_level\": c} for other units", file=file,
                        column="drive_mapping")
    if m["kind"] == "constant":
        c = m.get("f_hat_per_drive_level")
        if not (isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) and c > 0):
            raise DataError(f"{file}: drive_mapping 'constant' needs a positive number f_hat_per_drive_level, got {c!r}",
                            file=file, column="drive_mapping")
        sd = m.get("sd_dex", 0.0)
        if not (isinstance(sd, (int, float)) and not isinstance(sd, bool) and 0 <= sd <= 3):
            raise DataError(f"{file}: drive_mapping 'sd_dex' (the constant's uncertainty, decades; the calibration "
                            f"then fits the factor) must be a number in [0, 3], got {sd!r}", file=file,
                            column="drive_mapping")


def sweep_shape_problem(f_hz, amplitude) -> tuple[str, int, str] | None:
    """The first reason (module docstring) why one sweep (frequencies ascending, amplitudes > 0) cannot be fitted as
    a single resonance: (text, index of the offending point in the sweep, column), or None when it can."""
    f, a = np.asarray(f_hz, float), np.asarray(amplitude, float)
    k = int(np.argmax(a))
    peak = a[k]
    window = f"the swept window {fmt_float(f[0])}..{fmt_float(f[-1])} Hz"
    if k in (0, len(a) - 1):
        return (f"its peak (f_Hz {fmt_float(f[k])}) is at an edge of {window}: the resonance is not inside it; "
                "sweep wider", k, "f_Hz")
    side = "low" if a[0] >= HALF_POWER * peak else "high" if a[-1] >= HALF_POWER * peak else None
    if side is not None:
        edge = 0 if side == "low" else len(a) - 1
        return (f"its amplitude at the {side}-frequency edge of {window} is {a[edge] / peak:.2f} of the peak, above "
                f"the half-power level 1/sqrt 2: the width (Q^-1) is not measured; sweep wider", edge, "f_Hz")
    in_band = int(np.sum(a >= HALF_POWER * peak))
    if in_band < MIN_POINTS_IN_BAND:
        return (f"only {in_band} frequencies lie inside its half-power band (amplitude >= peak / sqrt 2) around "
                f"f_Hz {fmt_float(f[k])}; at least {MIN_POINTS_IN_BAND} are needed to measure the width: sweep finer",
                k, "f_Hz")
    steps = np.abs(np.diff(a)) / peak
    i = int(np.argmax(steps))
    if steps[i] > FOLD_JUMP_SHARE:
        return (f"its amplitude jumps by {steps[i]:.2f} of the peak between f_Hz {fmt_float(f[i])} and "
                f"{fmt_float(f[i + 1])}: a fold (a nonlinear resonance that jumps, hysteretic between up and down "
                "sweeps), which the single-mode fit cannot represent", i + 1, _AMPLITUDE)
    interior = np.nonzero((a[1:-1] >= a[:-2]) & (a[1:-1] >= a[2:]))[0] + 1
    for j in interior:
        if j == k or a[j] < SECOND_PEAK_SHARE * peak:
            continue
        lo, hi = sorted((j, k))
        if np.min(a[lo:hi + 1]) < DIP_SHARE * a[j]:
            return (f"it has two peaks, at f_Hz {fmt_float(f[k])} and {fmt_float(f[j])} ({a[j] / peak:.2f} of the "
                    "first, a dip between them): two modes or a split mode, not one resonance", j, _AMPLITUDE)
    return None


def hysteresis_problem(f_hz, amplitude, sigma, direction) -> tuple[str, int, str] | None:
    """Where one sweep holds both directions: the first frequency of the up sweep at which the down sweep
    (interpolated linearly in f) differs from it by more than HYSTERESIS_SHARE of the peak plus 3 sd (NaN sd: 0),
    as sweep_shape_problem's (text, index, column), or None (one direction only, or the two agree)."""
    f, a, d = np.asarray(f_hz, float), np.asarray(amplitude, float), np.asarray(direction)
    sd = np.where(np.isfinite(sigma), sigma, 0.0)
    up, down = np.nonzero(d == "up")[0], np.nonzero(d == "down")[0]
    if len(up) < 2 or len(down) < 2:
        return None
    common = up[(f[up] >= f[down].min()) & (f[up] <= f[down].max())]
    a_down = np.interp(f[common], f[down], a[down])
    sd_down = np.interp(f[common], f[down], sd[down])
    excess = np.abs(a[common] - a_down) - HYSTERESIS_SHARE * a.max() - 3.0 * np.hypot(sd[common], sd_down)
    if not len(common) or np.max(excess) <= 0:
        return None
    i = common[int(np.argmax(excess > 0))]
    return (f"its up and down sweeps differ by {abs(a[i] - np.interp(f[i], f[down], a[down])) / a.max():.2f} of the "
            f"peak at f_Hz {fmt_float(f[i])} (more than {HYSTERESIS_SHARE:g} of it plus 3 sd): hysteresis, a nonlinear "
            "resonance past its fold, which the single-mode fit cannot represent", int(i), _AMPLITUDE)


def drive_order_problem(levels, peaks, peak_sds) -> tuple[str, int] | None:
    """The first drive level (index into the condition's sweeps, ascending in level) whose peak amplitude lies below
    the previous level's by more than DRIVE_PEAK_SLACK of it plus 3 sd (NaN sd: 0), as (text, index), or None."""
    for i in range(1, len(levels)):
        sd = math.hypot(*(0.0 if not math.isfinite(v) else v for v in (peak_sds[i - 1], peak_sds[i])))
        if peaks[i] < peaks[i - 1] * (1.0 - DRIVE_PEAK_SLACK) - 3.0 * sd:
            return (f"its peak amplitude {fmt_float(peaks[i])} at drive_level {fmt_float(levels[i])} is below "
                    f"{fmt_float(peaks[i - 1])} at the lower drive_level {fmt_float(levels[i - 1])}: a resonance's "
                    "peak rises with its drive (mislabelled or mixed-up drive levels?)", i)
    return None


def sweep_problems(sw: "Sweeps", file, rows=None) -> Problems:
    """Every sweep of sw that fails sweep_shape_problem or drive_order_problem, as Problems naming file, column and
    the data row (rows: the data row of each of sw's rows, default none)."""
    problems = Problems()
    amp_col = f"amplitude_{sw.amplitude_unit}"
    row_of = (lambda i: None) if rows is None else (lambda i: int(rows[i]))  # noqa: E731
    peaks = {}
    for j in range(sw.n_sweeps):
        idx = sw.sweep_rows(j)
        wave, p, level = sw.sweep_key(j)
        name = f"the sweep (wave {wave}, p_MPa {mpa_text(p)}, drive_level {fmt_float(level)})"
        bad = hysteresis_problem(sw.f_hz[idx], sw.amplitude[idx], sw.sigma[idx], sw.direction[idx])
        bad = sweep_shape_problem(sw.f_hz[idx], sw.amplitude[idx]) if bad is None else bad
        if bad is not None:
            text, at, column = bad
            problems.add(file, amp_col if column == _AMPLITUDE else column, row_of(idx[at]), f"{name}: {text}")
        k = idx[int(np.argmax(sw.amplitude[idx]))]
        peaks.setdefault((wave, p), []).append((level, float(sw.amplitude[k]), float(sw.sigma[k]), k))
    for (wave, p), rows_k in peaks.items():
        levels, pk, sd, at = zip(*sorted(rows_k))
        bad = drive_order_problem(levels, pk, sd)
        if bad is not None:
            text, i = bad
            problems.add(file, "drive_level", row_of(at[i]),
                         f"the sweep (wave {wave}, p_MPa {mpa_text(p)}, drive_level {fmt_float(levels[i])}): {text}")
    return problems


def load_sweeps(path) -> Sweeps:
    """Load and validate a sweep folder (module docstring). Raises DataError naming file, column and row."""
    folder = pathlib.Path(path).expanduser()
    if not folder.is_dir():
        raise DataError(f"{folder}: not a sweep folder (expected a directory holding {RESONANCE_FILE} and "
                        f"{SWEEP_METADATA_FILE})", file=folder)
    folder = folder.resolve()
    res_file, meta_file = folder / RESONANCE_FILE, folder / SWEEP_METADATA_FILE
    for f in (meta_file, res_file):
        if not f.is_file():
            raise DataError(f"{f}: required file is missing", file=f)
    try:
        meta = json.loads(read_utf8(meta_file))
    except json.JSONDecodeError as e:
        raise DataError(f"{meta_file}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})",
                        file=meta_file) from None
    check_metadata(meta, str(meta_file))
    header_text = read_utf8(res_file).splitlines()[0] if res_file.stat().st_size else ""
    amp_cols = [h.strip() for h in header_text.split(",") if h.strip().startswith("amplitude_")]
    if len(amp_cols) != 1:
        raise DataError(f"{res_file}: needs exactly one amplitude column named amplitude_<unit> (e.g. amplitude_m for "
                        f"a displacement in metres), found {amp_cols or 'none'}", file=res_file, column="amplitude")
    amp_col = amp_cols[0]
    unit = amp_col[len("amplitude_"):]
    _check_mapping(meta, str(meta_file), unit)
    table = read_table(res_file, ("wave", "p_MPa", "drive_level", "f_Hz", amp_col), ("sigma", "direction"))
    file, problems = table.file, Problems()
    parsed = []
    for row, cells in table.rows:
        wave = parse_wave(cells["wave"], file, row, problems)
        p = parse_pressure(cells["p_MPa"], file, row, problems)
        level = parse_number(cells["drive_level"], file, "drive_level", row, problems)
        if level is not None and level <= 0:
            problems.add(file, "drive_level", row, f"drive_level must be > 0, got {cells['drive_level']}")
            level = None
        fr = parse_number(cells["f_Hz"], file, "f_Hz", row, problems)
        if fr is not None and not F_HZ_RANGE[0] <= fr <= F_HZ_RANGE[1]:
            problems.add(file, "f_Hz", row, f"f_Hz = {cells['f_Hz']} is outside {F_HZ_RANGE[0]:g}..{F_HZ_RANGE[1]:g} "
                         "Hz: wrong units? (the column is the drive frequency in Hz, not kHz or rad/s)")
            fr = None
        a = parse_number(cells[amp_col], file, amp_col, row, problems)
        if a is not None and a <= 0:
            problems.add(file, amp_col, row, f"an amplitude must be > 0, got {cells[amp_col]}")
            a = None
        s = parse_number(cells.get("sigma", ""), file, "sigma", row, problems, required=False)
        if s is not None and not math.isnan(s) and s <= 0:
            problems.add(file, "sigma", row, f"sigma must be > 0 (leave the cell empty if unknown), got {cells['sigma']}")
            s = None
        direction = cells.get("direction", "").strip().lower()
        if direction not in ("", *DIRECTIONS):
            problems.add(file, "direction", row, f"direction must be one of {list(DIRECTIONS)} or empty (not "
                         f"recorded), got {cells['direction']!r}")
            direction = None
        if None not in (wave, p, level, fr, a, s, direction):
            parsed.append((row, wave, p, level, fr, a, s, direction))
    problems.raise_if_any()
    first = {}
    for row, wave, p, level, fr, *_, direction in parsed:
        key = (wave, p, level, fr, direction)
        if key in first:
            swept = f", direction {direction}" if direction else ""
            problems.add(file, "f_Hz", row, f"duplicated row (wave {wave}, p_MPa {mpa_text(p)}, drive_level {level!r}, "
                         f"f_Hz {fr!r}{swept}): same as data row {first[key]}")
        else:
            first[key] = row
    problems.raise_if_any()
    parsed.sort(key=lambda r: (WAVES.index(r[1]), r[2], r[3], r[4], r[7]))
    keys = [(r[1], r[2], r[3]) for r in parsed]
    uniq = list(dict.fromkeys(keys))
    sweep = np.array([uniq.index(k) for k in keys], dtype=np.int64)
    for j, (wave, p, level) in enumerate(uniq):
        n = int(np.sum(sweep == j))
        if n < MIN_POINTS_PER_SWEEP:
            rows = [r[0] for r, sj in zip(parsed, sweep) if sj == j]
            problems.add(file, "f_Hz", rows[0], f"the sweep (wave {wave}, p_MPa {mpa_text(p)}, drive_level {level!r}) "
                         f"has {n} frequencies; at least {MIN_POINTS_PER_SWEEP} are needed to fit a resonance")
    problems.raise_if_any()
    col = lambda i, dtype=float: frozen([r[i] for r in parsed], dtype)  # noqa: E731
    sw = Sweeps(folder, meta, col(1, "<U1"), col(2), col(3), col(4), col(5), col(6), frozen(sweep), unit,
                m_from_mm(meta["L_mm"]), float(meta["rho_kg_per_m3"]), col(7, "<U4"))
    sweep_problems(sw, file, [r[0] for r in parsed]).raise_if_any()
    return sw


def write_sweeps(path, sweeps: Sweeps) -> pathlib.Path:
    """Write a sweep folder that load_sweeps reads back (numbers as shortest round-trip text)."""
    from ..files import write_text_atomic

    folder = pathlib.Path(path).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(folder / SWEEP_METADATA_FILE, json.dumps(sweeps.metadata, indent=2, allow_nan=False) + "\n")
    swept = bool(np.any(sweeps.direction != ""))  # the column only where a direction was recorded
    lines = [f"wave,p_MPa,drive_level,f_Hz,amplitude_{sweeps.amplitude_unit},sigma" + (",direction" if swept else "")]
    for i in range(len(sweeps.f_hz)):
        cells = [str(sweeps.wave[i]), mpa_text(sweeps.p[i]), fmt_float(sweeps.drive_level[i]),
                 fmt_float(sweeps.f_hz[i]), fmt_float(sweeps.amplitude[i]), fmt_float(sweeps.sigma[i])]
        lines.append(",".join(cells + ([str(sweeps.direction[i])] if swept else [])))
    write_text_atomic(folder / RESONANCE_FILE, "\n".join(lines) + "\n")
    return folder


def sweeps_from_rows(meta, rows, sweep, f_ref, L, rho) -> Sweeps:
    num = lambda x: float(fmt_float(x))  # noqa: E731
    return Sweeps(None, meta, frozen([r[0] for r in rows], "<U1"), frozen([r[1] for r in rows]),
                  frozen([num(r[2] / f_ref) for r in rows]), frozen([num(r[3]) for r in rows]),
                  frozen([num(r[4]) for r in rows]), frozen([num(r[5]) for r in rows]),
                  frozen(np.asarray(sweep, np.int64)), "m", m_from_mm(meta["L_mm"]), float(rho))
