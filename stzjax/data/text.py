"""Numbers <-> text, exactly. One function per direction, shared by loader, writer and generator.

Floats are written with `repr` (the shortest string that reads back to the same double), and unit
changes by powers of ten (MPa -> Pa, mm -> m) are done in decimal arithmetic, so no rounding is
added on the way to or from a file.
"""

from __future__ import annotations

import math
import warnings
from decimal import Decimal

import numpy as np

__all__: list[str] = []  # package-internal helpers: the modules beside it import them by name


def fmt_float(x) -> str:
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


def pa_from_mpa_text(text: str) -> float:
    return _parse_scaled(text, 6)


def mpa_text(p_pa: float) -> str:
    return _scaled_text(p_pa, -6)


def m_from_mm(x_mm: float) -> float:
    return _parse_scaled(repr(float(x_mm)), -3)


def mm_from_m(x_m: float) -> float:
    return float(_scaled_text(x_m, 3))


def hz_text(omega: float) -> str:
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
