"""Dataset folders: load and validate, write, and generate synthetic data from the model.

A dataset is a folder holding four files (full description with units in data/README.md):

    conditions.csv   wave, p_MPa, v0_m_per_s[, f_drive_Hz]        one row per (wave, pressure)
    softening.csv    wave, p_MPa, f_hat, dmod_rel[, sigma]        required
    compaction.csv   wave, p_MPa, f_hat, dV_rel[, sigma]          optional
    metadata.json    L_mm, rho_kg_per_m3, grain_diameter_mm, provenance, synthetic, generator

`load_dataset` turns a folder into a `Dataset` (SI units, rows sorted by wave S then P, pressure,
f_hat) or raises a `DataError` naming the file, column and row of every problem it finds.
`write_dataset` writes a `Dataset` so that `load_dataset` gives it back exactly, bit for bit.
`generate_synthetic` makes a dataset from a forward model (closed form by default) with Gaussian
noise; `generate_reconstructed` is the shipped `data/reconstructed` dataset (MODEL.md section 7:
the paper prints no data, so the shipped curves are the paper's model, not measurements).

Numbers travel through text the same way in every path (loader, writer, generator): floats are
written with `repr` (the shortest string that reads back to the same double) and unit changes by
powers of ten (MPa -> Pa, mm -> m) are done in decimal arithmetic, so no rounding is added.
"""

from __future__ import annotations

import csv
import dataclasses
import importlib
import json
import math
import pathlib
import warnings
from collections.abc import Callable, Mapping, Sequence
from decimal import Decimal, InvalidOperation
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import closed_form
from .params import (
    DEFAULT_GRAIN_DIAMETER,
    DEFAULT_L,
    DEFAULT_RHO,
    RECON_ALPHA_EXPONENT,
    RECON_ALPHA_REF,
    RECON_P_REF,
    RECON_PRESSURES_MPA,
    RECON_VP_OVER_VS,
    RECON_VS_REF,
    WAVES,
    Condition,
    STZParams,
    reconstructed_alpha,
    reconstructed_v0,
    take_rows,
)

__all__ = [
    "ConditionTable",
    "Curves",
    "DataError",
    "Dataset",
    "DEFAULT_SEED",
    "generate_reconstructed",
    "generate_synthetic",
    "load_dataset",
    "reconstructed_path",
    "regenerate",
    "write_dataset",
]

CONDITIONS_FILE = "conditions.csv"
SOFTENING_FILE = "softening.csv"
COMPACTION_FILE = "compaction.csv"
METADATA_FILE = "metadata.json"

CONDITION_COLUMNS = ("wave", "p_MPa", "v0_m_per_s")
CONDITION_OPTIONAL = ("f_drive_Hz",)
# (file, value column) per observable family; both families share the other columns.
FAMILIES = {"softening": (SOFTENING_FILE, "dmod_rel"), "compaction": (COMPACTION_FILE, "dV_rel")}
CURVE_OPTIONAL = ("sigma",)

METADATA_KEYS = ("L_mm", "rho_kg_per_m3", "grain_diameter_mm", "provenance", "synthetic", "generator")

#: Relative tolerance within which two p_MPa values (parsed from text) name the same pressure.
PRESSURE_RTOL = 1e-9
#: Plausible ranges; a value outside is almost surely in the wrong unit.
P_MPA_MAX = 1e3
V0_RANGE = (1.0, 1e4)  # m/s
L_MM_RANGE = (0.1, 1e4)
RHO_RANGE = (100.0, 3e4)  # kg/m^3
GRAIN_MM_RANGE = (1e-3, 100.0)
MAX_LISTED_PROBLEMS = 20

#: Seed of the shipped reconstruction (the paper's arXiv month).
DEFAULT_SEED = 20221001


def _log_grid(lo: float, hi: float, num: int) -> np.ndarray:
    """geomspace rounded to 15 significant digits: numpy's vectorized pow differs by an ulp between
    CPUs (and gives 9.999999999999999e-06 for 1e-5); the rounded grid is the same everywhere."""
    return np.array([float(f"{x:.15g}") for x in np.geomspace(lo, hi, num)])


RECON_F_SOFT = _log_grid(1e-6, 1e-4, 13)
RECON_F_COMP = _log_grid(1e-6, 3e-5, 10)
RECON_COMP_PRESSURES_MPA = (0.141,)
RECON_NOISE_SOFT = 0.002
RECON_NOISE_COMP = 2e-6


# --------------------------------------------------------------------------------------------
# Errors


class DataError(ValueError):
    """A dataset file is missing, malformed or implausible.

    The message names the file and, where relevant, the column and the data row (1-based,
    header not counted; the file line, i.e. the spreadsheet row, is that plus one). When several
    problems are found they are all listed; `file`, `column`, `row` describe the first one and
    `problems` holds every one as (file, column, row, text).
    """

    def __init__(self, message: str, *, file=None, column=None, row=None, problems=()):
        super().__init__(message)
        self.file = None if file is None else str(file)
        self.column = column
        self.row = row
        self.problems = tuple(problems) or ((self.file, column, row, message),)


def _where(file, column=None, row=None) -> str:
    parts = [str(file)]
    if column is not None:
        parts.append(f"column '{column}'")
    if row is not None:
        parts.append(f"data row {row} (line {row + 1})")
    return ", ".join(parts)


class _Problems:
    """Collects problems so one load reports all of a file's mistakes, not just the first."""

    def __init__(self):
        self.items: list[tuple[str, str | None, int | None, str]] = []

    def add(self, file, column, row, text: str) -> None:
        self.items.append((str(file), column, row, text))

    def raise_if_any(self) -> None:
        if not self.items:
            return
        lines = [f"{_where(f, c, r)}: {t}" for f, c, r, t in self.items[:MAX_LISTED_PROBLEMS]]
        if len(self.items) > MAX_LISTED_PROBLEMS:
            lines.append(f"... and {len(self.items) - MAX_LISTED_PROBLEMS} more")
        msg = lines[0] if len(lines) == 1 else f"{len(self.items)} problems:\n  " + "\n  ".join(lines)
        f, c, r, _ = self.items[0]
        raise DataError(msg, file=f, column=c, row=r, problems=self.items)


# --------------------------------------------------------------------------------------------
# Containers


def _frozen(a, dtype=None) -> np.ndarray:
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


def _arrays_equal(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
        return False
    if a.dtype.kind == "f":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


def _fields_equal(a, b) -> bool:
    if type(a) is not type(b):
        return NotImplemented
    return all(_arrays_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))


@dataclasses.dataclass(frozen=True)
class Curves:
    """One observable family (softening or compaction): n points, sorted by (wave S|P, p, f_hat).

    wave: (n,) str, 'S' or 'P'.
    p: (n,) float, confining pressure, Pa.
    f_hat: (n,) float, normalized drive amplitude (dimensionless, > 0).
    value: (n,) float, dmod_rel = mu(f)/mu(f->0) - 1 or dV_rel = V(f)/V(f->0) - 1 (dimensionless).
    sigma: (n,) float, one-sd measurement error of `value` (same units), NaN where none given.
    cond_idx: (n,) int, row of `Dataset.conditions` the point was measured at.
    """

    wave: np.ndarray
    p: np.ndarray
    f_hat: np.ndarray
    value: np.ndarray
    sigma: np.ndarray
    cond_idx: np.ndarray

    def __len__(self) -> int:
        return len(self.f_hat)

    __eq__ = _fields_equal

    @classmethod
    def empty(cls) -> Curves:
        f = _frozen([], float)
        return cls(_frozen([], "<U1"), f, f, f, f, _frozen([], np.int64))


@dataclasses.dataclass(frozen=True)
class ConditionTable:
    """The k experimental conditions (one per wave and pressure), sorted by (wave S|P, p).

    wave: (k,) str, 'S' or 'P'.
    p: (k,) float, Pa.
    v0: (k,) float, unperturbed wave speed (f -> 0), m/s.
    omega: (k,) float, angular drive frequency, rad/s: 2 pi f_drive_Hz, or the fundamental
        pi v0 / L where the file gives no f_drive_Hz.
    pressure_idx: (k,) int, index into `Dataset.pressures` (alpha is per pressure, shared by S, P).
    """

    wave: np.ndarray
    p: np.ndarray
    v0: np.ndarray
    omega: np.ndarray
    pressure_idx: np.ndarray

    def __len__(self) -> int:
        return len(self.p)

    __eq__ = _fields_equal

    @property
    def is_p(self) -> np.ndarray:
        """(k,) float, 0.0 for S and 1.0 for P: the encoding of `stzjax.params.Condition.is_p`."""
        return (self.wave == "P").astype(float)


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A loaded (or generated) dataset in SI units.

    path: the folder it was loaded from (None if built in memory); not part of equality.
    metadata: the metadata.json object, as loaded.
    conditions: the k conditions; softening / compaction points refer to them by `cond_idx`.
    softening: the softening curves (at least one point).
    compaction: the compaction curves (len 0 when the folder has no compaction.csv).
    pressures: (n_p,) sorted unique pressures of the conditions, Pa.
    L: pack height, m (from metadata L_mm).
    rho: density for modulus = rho v0^2, kg/m^3 (metadata rho_kg_per_m3; the paper's rho_G).
    """

    path: pathlib.Path | None
    metadata: dict
    conditions: ConditionTable
    softening: Curves
    compaction: Curves
    pressures: np.ndarray
    L: float
    rho: float

    def __eq__(self, other):
        if not isinstance(other, Dataset):
            return NotImplemented
        return (
            self.metadata == other.metadata
            and self.conditions == other.conditions
            and self.softening == other.softening
            and self.compaction == other.compaction
            and _arrays_equal(self.pressures, other.pressures)
            and self.L == other.L
            and self.rho == other.rho
        )

    def __repr__(self) -> str:
        return (
            f"Dataset(path={str(self.path)!r}, conditions={len(self.conditions)}, "
            f"pressures={len(self.pressures)}, softening={len(self.softening)}, "
            f"compaction={len(self.compaction)}, synthetic={self.metadata.get('synthetic')!r})"
        )

    def make_conditions(self, alpha_per_pressure) -> Condition:
        """Batched `Condition` of the k conditions, leaves of shape (k,).

        alpha_per_pressure: (n_p,) STZ rates alpha at `self.pressures`, 1/s (a scalar is
        broadcast). May be a traced jax array (jit, grad, numpyro): no value checks here, only
        the static shape. Index the result per data point with
        `jax.tree_util.tree_map(lambda x: x[curves.cond_idx], cond)`.
        """
        alpha = jnp.asarray(alpha_per_pressure, dtype=jnp.result_type(float))
        n_p = len(self.pressures)
        if alpha.ndim == 0:
            alpha = jnp.broadcast_to(alpha, (n_p,))
        if alpha.shape != (n_p,):
            raise ValueError(
                f"alpha_per_pressure has shape {alpha.shape}; expected ({n_p},), one per pressure "
                f"in Dataset.pressures"
            )
        c = self.conditions
        k = len(c)
        return Condition(
            is_p=jnp.asarray(c.is_p),
            p=jnp.asarray(c.p),
            modulus0=jnp.asarray(self.rho * c.v0**2),
            omega=jnp.asarray(c.omega),
            alpha=alpha[jnp.asarray(c.pressure_idx)],
            rho=jnp.full((k,), self.rho),
            L=jnp.full((k,), self.L),
        )


# --------------------------------------------------------------------------------------------
# Number <-> text. One function per direction, shared by loader, writer and generator.


def _fmt_float(x) -> str:
    """Shortest text that reads back to the same double; '' for NaN (an empty cell)."""
    x = float(x)
    return "" if math.isnan(x) else repr(x)


def _scaled_text(x: float, exponent: int) -> str:
    """Text of x * 10**exponent, exact in decimal, such that _parse_scaled(text, -exponent) == x."""
    d = Decimal(repr(float(x))).scaleb(exponent).normalize()
    return format(d, "f") if d == 0 or 1e-6 <= abs(d) < 1e12 else str(d)


def _parse_scaled(text: str, exponent: int) -> float:
    """float(text) * 10**exponent, correctly rounded once (no float multiplication)."""
    return float(Decimal(text.strip()).scaleb(exponent))


def _pa_from_mpa_text(text: str) -> float:
    return _parse_scaled(text, 6)


def _mpa_text(p_pa: float) -> str:
    return _scaled_text(p_pa, -6)


def _m_from_mm(x_mm: float) -> float:
    return _parse_scaled(repr(float(x_mm)), -3)


def _mm_from_m(x_m: float) -> float:
    return float(_scaled_text(x_m, 3))


def _fundamental_omega(v0, L):
    """pi v0 / L, rad/s; the loader and writer must evaluate it identically (same op order)."""
    return np.pi * np.asarray(v0, dtype=float) / L


def _hz_text(omega: float) -> str:
    """Text f such that 2 pi float(f) == omega, if one exists; else the nearest (warns)."""
    f = omega / (2.0 * np.pi)
    # x -> fl(2 pi x) skips some doubles, so look a few ulps either side of the quotient.
    candidates, lo, hi = [f], f, f
    for _ in range(8):
        lo, hi = np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf)
        candidates += [lo, hi]
    exact = [repr(float(c)) for c in candidates if 2.0 * np.pi * float(c) == omega]
    if exact:
        return min(exact, key=len)  # several doubles may map to omega: write the shortest text
    warnings.warn(
        f"omega = {omega!r} rad/s has no exact f_drive_Hz text; writing {f!r} Hz, which reads back "
        "within one rounding of omega",
        stacklevel=3,
    )
    return repr(float(f))


# --------------------------------------------------------------------------------------------
# CSV tables as text


@dataclasses.dataclass
class _Table:
    """A CSV file as text: header and (data row number, {column: cell}) per non-blank row."""

    file: str
    header: list[str]
    rows: list[tuple[int, dict[str, str]]]


def _read_table(path: pathlib.Path, required: Sequence[str], optional: Sequence[str]) -> _Table:
    """Read a CSV into a `_Table`, checking header and shape; raises DataError."""
    file = str(path)
    if path.stat().st_size == 0:
        raise DataError(f"{file}: the file is empty (0 bytes); expected the header "
                        f"{','.join(required)} and data rows", file=file)
    # utf-8-sig: spreadsheets often write a byte-order mark that would glue onto the first name.
    with open(path, newline="", encoding="utf-8-sig") as fh:
        records = list(csv.reader(fh))
    if not records or not any(cell.strip() for cell in records[0]):
        raise DataError(f"{file}: the first line must be the header {','.join(required)}", file=file)
    header = [h.strip() for h in records[0]]
    problems = _Problems()
    seen = set()
    for h in header:
        if h in seen:
            problems.add(file, h, None, "column appears twice in the header")
        seen.add(h)
    for col in required:
        if col not in header:
            problems.add(file, col, None, f"missing column (the header has: {', '.join(header)}; "
                         f"required: {', '.join(required)})")
    unknown = [h for h in header if h not in required and h not in optional]
    if unknown:
        warnings.warn(f"{file}: ignoring unknown column(s) {', '.join(map(repr, unknown))} "
                      f"(known: {', '.join(list(required) + list(optional))})", stacklevel=3)
    problems.raise_if_any()
    rows = []
    for i, rec in enumerate(records[1:], start=1):
        if not any(cell.strip() for cell in rec):
            continue  # blank lines (often a trailing one) carry nothing
        if len(rec) > len(header) and not any(c.strip() for c in rec[len(header):]):
            rec = rec[: len(header)]  # trailing commas from spreadsheets
        if len(rec) != len(header):
            problems.add(file, None, i, f"has {len(rec)} fields but the header has {len(header)}")
            continue
        rows.append((i, {h: cell.strip() for h, cell in zip(header, rec)}))
    problems.raise_if_any()
    if not rows:
        raise DataError(f"{file}: the file has a header but no data rows", file=file)
    return _Table(file, header, rows)


def _write_table(path: pathlib.Path, table: _Table) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(table.header)
        for _, row in table.rows:
            w.writerow([row[h] for h in table.header])


# --------------------------------------------------------------------------------------------
# Cell parsers: each returns the value or None after recording a problem.


def _number(cell: str, file, col, row, problems, *, required=True) -> float | None:
    if cell == "":
        if required:
            problems.add(file, col, row, "empty value")
            return None
        return math.nan
    try:
        x = float(cell)
    except ValueError:
        problems.add(file, col, row, f"not a number: {cell!r}")
        return None
    if math.isnan(x):
        problems.add(file, col, row, f"value is NaN ({cell!r})"
                     + ("" if required else "; leave the cell empty if there is no value"))
        return None
    if math.isinf(x):
        problems.add(file, col, row, f"value is infinite ({cell!r})")
        return None
    return x


def _wave(cell: str, file, row, problems) -> str | None:
    w = cell.upper()
    if w not in WAVES:
        problems.add(file, "wave", row, f"unknown wave {cell!r}: expected 'S' (shear) or "
                     "'P' (compressional)")
        return None
    return w


def _pressure(cell: str, file, row, problems) -> float | None:
    """p_MPa cell -> Pa, with the unit checks."""
    x = _number(cell, file, "p_MPa", row, problems)
    if x is None:
        return None
    if x <= 0:
        problems.add(file, "p_MPa", row, f"pressure must be > 0 MPa, got {cell}")
        return None
    if x > P_MPA_MAX:
        problems.add(file, "p_MPa", row, f"p_MPa = {cell} looks like Pa, not MPa (the column is "
                     f"in MPa: divide by 1e6); values above {P_MPA_MAX:g} MPa are not plausible")
        return None
    try:
        return _pa_from_mpa_text(cell)
    except InvalidOperation:  # float() accepts a few spellings Decimal does not
        problems.add(file, "p_MPa", row, f"not a plain decimal number: {cell!r}")
        return None


def _same_pressure(a: float, b: float) -> bool:
    return abs(a - b) <= PRESSURE_RTOL * max(abs(a), abs(b))


def _wave_order(wave: str) -> int:
    return WAVES.index(wave)


# --------------------------------------------------------------------------------------------
# Tables -> containers


def _parse_conditions(table: _Table, L: float) -> tuple[ConditionTable, np.ndarray]:
    """conditions.csv -> (ConditionTable sorted by (wave, p), pressures (n_p,) Pa)."""
    file, problems = table.file, _Problems()
    parsed = []  # (row, wave, p, v0, f_drive_Hz or nan, p text)
    for row, cells in table.rows:
        wave = _wave(cells["wave"], file, row, problems)
        p = _pressure(cells["p_MPa"], file, row, problems)
        v0 = _number(cells["v0_m_per_s"], file, "v0_m_per_s", row, problems)
        if v0 is not None and not (V0_RANGE[0] <= v0 <= V0_RANGE[1]):
            hint = "km/s" if v0 < V0_RANGE[0] else "mm/s or cm/s"
            problems.add(file, "v0_m_per_s", row, f"v0 = {cells['v0_m_per_s']} is outside "
                         f"{V0_RANGE[0]:g}..{V0_RANGE[1]:g} m/s: wrong units? (looks like {hint})")
            v0 = None
        fd = _number(cells.get("f_drive_Hz", ""), file, "f_drive_Hz", row, problems, required=False)
        if fd is not None and not math.isnan(fd) and fd <= 0:
            problems.add(file, "f_drive_Hz", row, f"drive frequency must be > 0 Hz (or empty for "
                         f"the fundamental pi v0 / L), got {cells['f_drive_Hz']}")
            fd = None
        if None not in (wave, p, v0, fd):
            parsed.append((row, wave, p, v0, fd, cells["p_MPa"]))
    problems.raise_if_any()

    # Pressures within PRESSURE_RTOL are one pressure (alpha is shared by S and P at a pressure);
    # each takes the smallest value of its cluster so the result does not depend on row order.
    canon = {}
    ref = None
    for p in sorted({r[2] for r in parsed}):
        if ref is None or not _same_pressure(p, ref):
            ref = p
        canon[p] = ref
    first_row = {}
    for row, wave, p, *_rest, text in parsed:
        key = (wave, canon[p])
        if key in first_row:
            problems.add(file, "p_MPa", row, f"duplicated condition (wave {wave}, p_MPa {text}): "
                         f"same as data row {first_row[key]}; give each (wave, p) once")
        else:
            first_row[key] = row
    problems.raise_if_any()

    parsed.sort(key=lambda r: (_wave_order(r[1]), canon[r[2]]))
    wave = np.array([r[1] for r in parsed], dtype="<U1")
    p = np.array([canon[r[2]] for r in parsed], dtype=float)
    v0 = np.array([r[3] for r in parsed], dtype=float)
    fd = np.array([r[4] for r in parsed], dtype=float)
    omega = np.where(np.isnan(fd), _fundamental_omega(v0, L), 2.0 * np.pi * fd)
    pressures = np.unique(p)
    idx = np.searchsorted(pressures, p)
    table_out = ConditionTable(_frozen(wave), _frozen(p), _frozen(v0), _frozen(omega),
                               _frozen(idx, np.int64))
    return table_out, _frozen(pressures)


def _parse_curves(table: _Table, value_col: str, conditions: ConditionTable,
                  conditions_file: str) -> Curves:
    """softening.csv / compaction.csv -> Curves sorted by (wave, p, f_hat)."""
    file, problems = table.file, _Problems()
    by_wave = {w: [(i, conditions.p[i]) for i in range(len(conditions)) if conditions.wave[i] == w]
               for w in WAVES}
    parsed = []  # (row, cond_idx, f_hat, value, sigma)
    for row, cells in table.rows:
        wave = _wave(cells["wave"], file, row, problems)
        p = _pressure(cells["p_MPa"], file, row, problems)
        f = _number(cells["f_hat"], file, "f_hat", row, problems)
        if f is not None and f <= 0:
            problems.add(file, "f_hat", row, f"f_hat must be > 0, got {cells['f_hat']}: the "
                         f"observable is defined relative to f -> 0, so f_hat = 0 is the reference "
                         f"itself (value 0 by definition) and a negative drive means nothing")
            f = None
        elif f is not None and f >= 1:
            problems.add(file, "f_hat", row, f"f_hat = {cells['f_hat']} is not a plausible "
                         f"normalized (strain-like) drive amplitude (~1e-6..1e-4): wrong units?")
            f = None
        v = _number(cells[value_col], file, value_col, row, problems)
        if v is not None and not -1.0 < v < 1.0:
            problems.add(file, value_col, row, f"{value_col} = {cells[value_col]} is a relative "
                         f"change (ratio - 1) and must lie in (-1, 1): is it in percent?")
            v = None
        s = _number(cells.get("sigma", ""), file, "sigma", row, problems, required=False)
        if s is not None and not math.isnan(s) and s <= 0:
            problems.add(file, "sigma", row, f"sigma must be > 0 (leave the cell empty if "
                         f"unknown), got {cells['sigma']}")
            s = None
        if wave is not None and p is not None:
            match = [i for i, pc in by_wave[wave] if _same_pressure(p, pc)]
            if not match:
                have = ", ".join(_mpa_text(pc) for _, pc in by_wave[wave]) or "none"
                problems.add(file, "p_MPa", row, f"no condition (wave {wave}, p_MPa "
                             f"{cells['p_MPa']}) in {conditions_file} (its {wave} pressures, "
                             f"MPa: {have})")
            elif None not in (f, v, s):
                parsed.append((row, match[0], f, v, s))
    problems.raise_if_any()

    first_row = {}
    for row, ci, f, *_ in parsed:
        if (ci, f) in first_row:
            problems.add(file, "f_hat", row, f"duplicated row (wave {conditions.wave[ci]}, p_MPa "
                         f"{_mpa_text(conditions.p[ci])}, f_hat {f!r}): same as data row "
                         f"{first_row[(ci, f)]}")
        else:
            first_row[(ci, f)] = row
    problems.raise_if_any()

    parsed.sort(key=lambda r: (r[1], r[2]))  # conditions are sorted by (wave, p) already
    ci = np.array([r[1] for r in parsed], dtype=np.int64)
    return Curves(
        wave=_frozen(conditions.wave[ci]),
        p=_frozen(conditions.p[ci]),
        f_hat=_frozen([r[2] for r in parsed], float),
        value=_frozen([r[3] for r in parsed], float),
        sigma=_frozen([r[4] for r in parsed], float),
        cond_idx=_frozen(ci),
    )


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_metadata(meta: Any, file: str) -> None:
    """Check metadata.json's object (keys, types, plausible units); raises DataError."""
    problems = _Problems()
    if not isinstance(meta, dict):
        raise DataError(f"{file}: must hold a JSON object {{...}}, got {type(meta).__name__}", file=file)
    for key in METADATA_KEYS:
        if key not in meta:
            problems.add(file, key, None, f"missing key (required: {', '.join(METADATA_KEYS)})")
    for key, (lo, hi), hint in (("L_mm", L_MM_RANGE, "m"), ("rho_kg_per_m3", RHO_RANGE, "g/cm^3"),
                                ("grain_diameter_mm", GRAIN_MM_RANGE, "m")):
        if key not in meta:
            continue
        x = meta[key]
        if not _is_number(x) or x <= 0:
            problems.add(file, key, None, f"must be a positive finite number, got {x!r}")
        elif not lo <= x <= hi:
            problems.add(file, key, None, f"{x!r} is outside the plausible {lo:g}..{hi:g}: wrong "
                         f"units? (small values look like {hint})")
    if "provenance" in meta and not (isinstance(meta["provenance"], str) and meta["provenance"].strip()):
        problems.add(file, "provenance", None, "must be a non-empty string saying where the data come from")
    if "synthetic" in meta and not isinstance(meta["synthetic"], bool):
        problems.add(file, "synthetic", None, f"must be true or false, got {meta['synthetic']!r}")
    if "generator" in meta and not (meta["generator"] is None or isinstance(meta["generator"], dict)):
        problems.add(file, "generator", None, "must be an object with the generator settings, or "
                     f"null for measured data; got {meta['generator']!r}")
    problems.raise_if_any()


def _assemble(path, metadata: dict, tables: Mapping[str, _Table | None], files: Mapping[str, str]) -> Dataset:
    """Validated Dataset from metadata and text tables (the common back end of load and generate)."""
    _check_metadata(metadata, files["metadata"])
    L = _m_from_mm(metadata["L_mm"])
    rho = float(metadata["rho_kg_per_m3"])
    conditions, pressures = _parse_conditions(tables["conditions"], L)
    soft = _parse_curves(tables["softening"], FAMILIES["softening"][1], conditions, files["conditions"])
    comp = tables.get("compaction")
    comp = Curves.empty() if comp is None else _parse_curves(
        comp, FAMILIES["compaction"][1], conditions, files["conditions"])
    return Dataset(path, metadata, conditions, soft, comp, pressures, L, rho)


# --------------------------------------------------------------------------------------------
# Public: load, write, locate


def load_dataset(path) -> Dataset:
    """Load and validate a dataset folder (see the module docstring and data/README.md).

    Rows may come in any order: the result is sorted by (wave S then P, p, f_hat), nothing is
    dropped except blank lines. Raises DataError naming file, column and row of each problem.
    """
    folder = pathlib.Path(path).expanduser()
    if not folder.is_dir():
        raise DataError(f"{folder}: not a dataset folder (expected a directory holding "
                        f"{CONDITIONS_FILE}, {SOFTENING_FILE}, [{COMPACTION_FILE}], {METADATA_FILE})",
                        file=folder)
    folder = folder.resolve()
    files = {"conditions": folder / CONDITIONS_FILE, "softening": folder / SOFTENING_FILE,
             "compaction": folder / COMPACTION_FILE, "metadata": folder / METADATA_FILE}
    for key in ("metadata", "conditions", "softening"):
        if not files[key].is_file():
            raise DataError(f"{files[key]}: required file is missing", file=files[key])
    try:
        metadata = json.loads(files["metadata"].read_text(encoding="utf-8-sig"))
    except json.JSONDecodeError as e:
        raise DataError(f"{files['metadata']}: not valid JSON (line {e.lineno}, column {e.colno}: "
                        f"{e.msg})", file=files["metadata"]) from None
    _check_metadata(metadata, str(files["metadata"]))
    tables = {"conditions": _read_table(files["conditions"], CONDITION_COLUMNS, CONDITION_OPTIONAL)}
    for fam, (_, col) in FAMILIES.items():
        f = files[fam]
        if fam == "softening" or f.is_file():
            tables[fam] = _read_table(f, ("wave", "p_MPa", "f_hat", col), CURVE_OPTIONAL)
    return _assemble(folder, metadata, tables, {k: str(v) for k, v in files.items()})


def _tables_of(ds: Dataset) -> dict[str, _Table]:
    """Dataset -> text tables, the exact inverse of the parsers for datasets they produced."""
    c = ds.conditions
    fundamental = _fundamental_omega(c.v0, ds.L)
    rows = []
    for i in range(len(c)):
        fd = "" if c.omega[i] == fundamental[i] else _hz_text(float(c.omega[i]))
        rows.append((i + 1, {"wave": str(c.wave[i]), "p_MPa": _mpa_text(c.p[i]),
                             "v0_m_per_s": _fmt_float(c.v0[i]), "f_drive_Hz": fd}))
    tables = {"conditions": _Table(CONDITIONS_FILE, list(CONDITION_COLUMNS + CONDITION_OPTIONAL), rows)}
    for fam, (fname, col) in FAMILIES.items():
        cv: Curves = getattr(ds, fam)
        if fam == "compaction" and len(cv) == 0:
            tables[fam] = None
            continue
        rows = [(i + 1, {"wave": str(cv.wave[i]), "p_MPa": _mpa_text(cv.p[i]),
                         "f_hat": _fmt_float(cv.f_hat[i]), col: _fmt_float(cv.value[i]),
                         "sigma": _fmt_float(cv.sigma[i])}) for i in range(len(cv))]
        tables[fam] = _Table(fname, ["wave", "p_MPa", "f_hat", col, "sigma"], rows)
    return tables


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, (np.ndarray, jax.Array)):
        return np.asarray(x).tolist()
    raise TypeError(f"metadata value {x!r} of type {type(x).__name__} is not JSON-serializable")


def write_dataset(path, dataset: Dataset) -> None:
    """Write `dataset` into folder `path` (created if needed; the four files are overwritten).

    `load_dataset(path) == dataset` holds exactly for any dataset that `load_dataset` or
    `generate_synthetic` produced. The dataset is validated before anything is written (a
    DataError names the in-memory table). With no compaction points, a stale compaction.csv in
    the folder is removed, because it would otherwise be read back as data.
    """
    ds = dataset
    if _m_from_mm(ds.metadata.get("L_mm", math.nan)) != ds.L or ds.metadata.get("rho_kg_per_m3") != ds.rho:
        raise ValueError(f"Dataset.L = {ds.L!r} m / rho = {ds.rho!r} disagree with metadata L_mm = "
                         f"{ds.metadata.get('L_mm')!r} / rho_kg_per_m3 = "
                         f"{ds.metadata.get('rho_kg_per_m3')!r}; the metadata is what gets written")
    tables = _tables_of(ds)
    text_meta = json.dumps(ds.metadata, indent=2, allow_nan=False, default=_json_default) + "\n"
    back = _assemble(None, json.loads(text_meta), tables,
                     {"conditions": CONDITIONS_FILE, "softening": SOFTENING_FILE,
                      "compaction": COMPACTION_FILE, "metadata": METADATA_FILE})
    if back != ds:
        warnings.warn("write_dataset: the dataset is not exactly representable in the file format "
                      "(it was not produced by load_dataset / generate_synthetic); loading the "
                      "written folder gives a dataset equal to within float rounding", stacklevel=2)
    folder = pathlib.Path(path).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / METADATA_FILE).write_text(text_meta, encoding="utf-8")
    for fam, table in tables.items():
        target = folder / (CONDITIONS_FILE if fam == "conditions" else FAMILIES[fam][0])
        if table is None:
            target.unlink(missing_ok=True)
        else:
            _write_table(target, table)


def reconstructed_path() -> pathlib.Path:
    """The shipped reconstructed dataset folder, <repository>/data/reconstructed.

    Found relative to this file, so it exists for a source checkout or an editable install
    (the folder is not part of the installed package).
    """
    path = pathlib.Path(__file__).resolve().parent.parent / "data" / "reconstructed"
    if not (path / SOFTENING_FILE).is_file():
        raise FileNotFoundError(f"{path}: the shipped dataset is not there (it lives in the "
                                "repository, next to the stzjax package; regenerate it with "
                                "`python data/make_reconstructed.py`)")
    return path


# --------------------------------------------------------------------------------------------
# Synthetic data


def _qualname(fn: Callable) -> str:
    return f"{fn.__module__}.{fn.__qualname__}"


def _resolve(name: str) -> Callable:
    module, _, attr = name.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def _params_dict(params: STZParams) -> dict:
    return {f.name: float(getattr(params, f.name)) for f in dataclasses.fields(params)}


def _grid(f, name: str) -> list[float]:
    f = sorted(float(x) for x in np.atleast_1d(np.asarray(f, dtype=float)))
    if not f or not all(0 < x < 1 and math.isfinite(x) for x in f) or len(set(f)) != len(f):
        raise ValueError(f"{name} must be distinct finite f_hat values in (0, 1), got {f!r}")
    return f


def generate_synthetic(
    params: STZParams | None = None,
    pressures_Pa: Sequence[float] = tuple(p * 1e6 for p in RECON_PRESSURES_MPA),
    alpha_of_p: Callable | Sequence[float] = reconstructed_alpha,
    f_soft: Sequence[float] = RECON_F_SOFT,
    f_comp: Sequence[float] = RECON_F_COMP,
    comp_pressures_Pa: Sequence[float] = tuple(p * 1e6 for p in RECON_COMP_PRESSURES_MPA),
    noise_soft: float = RECON_NOISE_SOFT,
    noise_comp: float = RECON_NOISE_COMP,
    seed: int = DEFAULT_SEED,
    waves: Sequence[str] = WAVES,
    L: float = DEFAULT_L,
    rho: float = DEFAULT_RHO,
    v0_of: Callable[[str, float], float] = reconstructed_v0,
    *,
    softening_fn: Callable = closed_form.softening,
    compaction_fn: Callable = closed_form.compaction,
    grain_diameter: float = DEFAULT_GRAIN_DIAMETER,
    provenance: str | None = None,
    extra_generator: Mapping | None = None,
) -> Dataset:
    """Synthetic dataset from a forward model plus Gaussian noise (defaults: the reconstruction).

    params: STZ parameters (default STZParams(), the paper's).
    pressures_Pa: (n_p,) pressures, Pa; a condition per wave and pressure, driven at the
        fundamental omega = pi v0 / L.
    alpha_of_p: callable p [Pa] -> alpha [1/s], or (n_p,) alpha values in the order of pressures_Pa.
    f_soft: softening f_hat grid, used at every pressure and wave.
    f_comp, comp_pressures_Pa: compaction f_hat grid and the pressures (a subset of pressures_Pa)
        where compaction is measured, for every wave; empty comp_pressures_Pa gives no compaction.
    noise_soft, noise_comp: noise sd (dimensionless, like the values); the sigma column is this
        sd, or empty (NaN) when it is 0.
    seed: value = model + sd * z with z = numpy.random.default_rng(seed).standard_normal, drawn
        for all softening rows, then all compaction rows, in file order.
    waves: subset of ('S', 'P').
    L, rho: pack height (m) and density (kg/m^3); modulus0 = rho v0^2.
    v0_of: callable (wave, p [Pa]) -> v0 [m/s].
    softening_fn, compaction_fn: forward models (params, Condition, f) -> observable.

    The metadata's `generator` records every number needed to rebuild the data (`regenerate`).
    """
    params = STZParams() if params is None else params
    waves = [w for w in WAVES if w in {str(x).upper() for x in waves}]
    if not waves:
        raise ValueError("waves must contain 'S' and/or 'P'")
    # Canonical numbers: the ones the loader would read back from the written text.
    p_sorted = sorted({_pa_from_mpa_text(_mpa_text(p)) for p in pressures_Pa})
    if len(p_sorted) != len(pressures_Pa):
        raise ValueError(f"pressures_Pa must be distinct, got {list(pressures_Pa)!r}")
    if callable(alpha_of_p):
        alpha = [float(alpha_of_p(p)) for p in p_sorted]
    else:
        given = np.asarray(alpha_of_p, dtype=float)
        if given.shape != (len(pressures_Pa),):
            raise ValueError(f"alpha_of_p has shape {given.shape}; expected ({len(pressures_Pa)},)")
        order = np.argsort(np.asarray(pressures_Pa, dtype=float))
        alpha = [float(a) for a in given[order]]
    if not all(a > 0 and math.isfinite(a) for a in alpha):
        raise ValueError(f"alpha must be positive and finite, got {alpha!r}")
    comp_p = []
    for pc in comp_pressures_Pa:
        match = [p for p in p_sorted if _same_pressure(pc, p)]
        if not match:
            raise ValueError(f"compaction pressure {pc!r} Pa is not one of pressures_Pa")
        comp_p.append(match[0])
    comp_p = sorted(set(comp_p))
    f_soft = _grid(f_soft, "f_soft")
    f_comp = _grid(f_comp, "f_comp") if comp_p else []
    L_mm = _mm_from_m(L)
    v0 = {w: [float(v0_of(w, p)) for p in p_sorted] for w in waves}

    is_default_model = softening_fn is closed_form.softening and compaction_fn is closed_form.compaction
    import stzjax

    generator = {
        "function": "stzjax.data.generate_synthetic",
        "model": "closed form" if is_default_model else "custom",
        "softening_fn": _qualname(softening_fn),
        "compaction_fn": _qualname(compaction_fn),
        "stzjax_version": stzjax.__version__,
        "jax_version": jax.__version__,
        "numpy_version": np.__version__,
        "seed": int(seed),
        "params": _params_dict(params),
        "waves": waves,
        "pressures_MPa": [float(_mpa_text(p)) for p in p_sorted],
        "alpha_per_s": alpha,
        "v0_m_per_s": v0,
        "omega": "fundamental, pi v0 / L (f_drive_Hz empty)",
        "softening": {"f_hat": f_soft, "noise_sd": float(noise_soft)},
        "compaction": {"pressures_MPa": [float(_mpa_text(p)) for p in comp_p], "f_hat": f_comp,
                       "noise_sd": float(noise_comp)},
        "noise": "value = model + noise_sd * z, z = numpy.random.default_rng(seed).standard_normal(n); "
                 "softening rows first, then compaction rows, each in file order",
        **dict(extra_generator or {}),
    }
    metadata = {
        "L_mm": L_mm,
        "rho_kg_per_m3": float(rho),
        "grain_diameter_mm": _mm_from_m(grain_diameter),
        "provenance": provenance or ("Synthetic: generated by stzjax.data.generate_synthetic from "
                                     f"the {generator['model']} STZ model with Gaussian noise; not measured."),
        "synthetic": True,
        "generator": generator,
    }
    files = {"conditions": CONDITIONS_FILE, "softening": SOFTENING_FILE,
             "compaction": COMPACTION_FILE, "metadata": METADATA_FILE}
    cond_rows = [(0, {"wave": w, "p_MPa": _mpa_text(p), "v0_m_per_s": _fmt_float(v0[w][j]),
                      "f_drive_Hz": ""}) for w in waves for j, p in enumerate(p_sorted)]
    cond_table = _Table(CONDITIONS_FILE, list(CONDITION_COLUMNS + CONDITION_OPTIONAL), cond_rows)
    # A first pass gives the conditions exactly as they will be read back, for the model to use.
    _check_metadata(metadata, METADATA_FILE)
    conditions, pressures = _parse_conditions(cond_table, _m_from_mm(L_mm))
    skeleton = Dataset(None, metadata, conditions, Curves.empty(), Curves.empty(), pressures,
                       _m_from_mm(L_mm), float(rho))
    cond = skeleton.make_conditions(np.asarray(alpha))

    rng = np.random.default_rng(seed)
    tables = {"conditions": cond_table}
    for fam, grid, sd, fn, at in (("softening", f_soft, noise_soft, softening_fn, p_sorted),
                                  ("compaction", f_comp, noise_comp, compaction_fn, comp_p)):
        fname, col = FAMILIES[fam]
        idx = np.array([i for i in range(len(conditions)) if conditions.p[i] in at
                        for _ in grid], dtype=np.int64)
        f = np.array([x for i in range(len(conditions)) if conditions.p[i] in at for x in grid])
        if len(idx) == 0:
            tables[fam] = None
            continue
        model = np.asarray(fn(params, take_rows(cond, idx), jnp.asarray(f)), dtype=float)
        value = model + float(sd) * rng.standard_normal(len(idx))
        sigma = _fmt_float(sd if sd > 0 else math.nan)
        rows = [(i + 1, {"wave": str(conditions.wave[ci]), "p_MPa": _mpa_text(conditions.p[ci]),
                         "f_hat": _fmt_float(f[i]), col: _fmt_float(value[i]), "sigma": sigma})
                for i, ci in enumerate(idx)]
        tables[fam] = _Table(fname, ["wave", "p_MPa", "f_hat", col, "sigma"], rows)
    return _assemble(None, metadata, tables, files)


def generate_reconstructed(seed: int = DEFAULT_SEED, **overrides) -> Dataset:
    """The shipped dataset: the paper's closed-form model with its published parameters
    (STZParams()) at the reconstruction's laws (stzjax.params.RECON_*), plus Gaussian noise.

    overrides: any keyword of `generate_synthetic` (e.g. params=..., noise_soft=0.0).
    """
    laws = {
        "v_s0": "180 (p / 0.141 MPa)^(1/4) m/s",
        "v_p0": "1.7 v_s0",
        "alpha": "1e5 (p / 0.141 MPa)^(-1/2) 1/s",
        "omega": "2 pi v0 / (2 L): the fundamental, lambda = 2 L",
        "f_hat_softening": "numpy.geomspace(1e-6, 1e-4, 13) to 15 significant digits, at every pressure and wave",
        "f_hat_compaction": "numpy.geomspace(1e-6, 3e-5, 10) to 15 significant digits, at p = 0.141 MPa, S and P",
        "constants": {"p_ref_MPa": RECON_P_REF / 1e6, "vs_ref_m_per_s": RECON_VS_REF,
                      "vp_over_vs": RECON_VP_OVER_VS, "alpha_ref_per_s": RECON_ALPHA_REF,
                      "alpha_exponent": RECON_ALPHA_EXPONENT},
        "note": "the laws describe the defaults; the numeric fields above are authoritative",
    }
    provenance = (
        "RECONSTRUCTED, NOT MEASURED. The paper (Lieou, Laurent, Johnson, Jia, arXiv 2209.02146) "
        "prints no data values, wave speeds or alpha(p) (MODEL.md section 7). These curves are its "
        "closed-form STZ model with its published parameters, evaluated at assumed wave-speed and "
        "alpha(p) laws and the stated magnitudes, plus Gaussian noise; made by "
        "stzjax.data.generate_reconstructed (data/make_reconstructed.py)."
    )
    kw = {"provenance": provenance, "extra_generator": {"function": "stzjax.data.generate_reconstructed",
                                                        "reconstruction_laws": laws}}
    kw.update(overrides)
    return generate_synthetic(seed=seed, **kw)


def regenerate(metadata: Mapping) -> Dataset:
    """Rebuild a synthetic dataset from its metadata (the `generator` settings and provenance).

    The data equal the original's up to the last-bit rounding of the model's transcendental
    functions, which may differ between jax versions and CPUs; the noise is reproduced exactly
    (same numpy Generator stream). The version strings in the result are the current ones.
    """
    g = metadata.get("generator")
    if not isinstance(g, Mapping):
        raise ValueError("metadata has no generator settings: measured data cannot be regenerated")
    pressures = [_pa_from_mpa_text(repr(float(p))) for p in g["pressures_MPa"]]
    v0 = g["v0_m_per_s"]

    def v0_of(wave, p):
        return v0[wave][next(j for j, q in enumerate(pressures) if _same_pressure(p, q))]

    known = {"function", "model", "softening_fn", "compaction_fn", "stzjax_version", "jax_version",
             "numpy_version", "seed", "params", "waves", "pressures_MPa", "alpha_per_s",
             "v0_m_per_s", "omega", "softening", "compaction", "noise"}
    return generate_synthetic(
        STZParams(**g["params"]),
        pressures_Pa=pressures,
        alpha_of_p=g["alpha_per_s"],
        f_soft=g["softening"]["f_hat"],
        f_comp=g["compaction"]["f_hat"],
        comp_pressures_Pa=[_pa_from_mpa_text(repr(float(p))) for p in g["compaction"]["pressures_MPa"]],
        noise_soft=g["softening"]["noise_sd"],
        noise_comp=g["compaction"]["noise_sd"],
        seed=g["seed"],
        waves=g["waves"],
        L=_m_from_mm(metadata["L_mm"]),
        rho=metadata["rho_kg_per_m3"],
        v0_of=v0_of,
        softening_fn=_resolve(g["softening_fn"]),
        compaction_fn=_resolve(g["compaction_fn"]),
        grain_diameter=_m_from_mm(metadata["grain_diameter_mm"]),
        provenance=metadata["provenance"],
        extra_generator={k: v for k, v in g.items() if k not in known or k == "function"},
    )
