"""The generated tables shipped in the package (element_table.npz, fidelity_table.json) share one staleness rule.

Each table records the fingerprint of the code that built it: a sha256 of values that code computes at fixed inputs
(rounded to FINGERPRINT_DIGITS significant digits) and of its settings. A fingerprint that differs now means the
code changed since the table was built, and the table must be rebuilt (each table's module says how; the tests
check both).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from .files import write_atomic

#: Significant digits of each hashed value: last-bit differences between machines cannot flip them except by chance
#: (~1e-5 per value), and a change of the equations beyond 1e-10 relative shows.
FINGERPRINT_DIGITS = 10


def fingerprint_of(values, name: str = "values", digits: int = FINGERPRINT_DIGITS, **settings) -> str:
    """sha256 (hex) of `values` (any shape, rounded to `digits` significant digits, stored under `name`) and of the
    JSON-ready `settings`."""
    rounded = [f"{v + 0.0:.{digits - 1}e}" for v in np.asarray(values, dtype=float).ravel().tolist()]  # + 0.0: no "-0"
    blob = json.dumps({name: rounded, **settings}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def write_json_table(path, doc: dict) -> None:
    """Write a JSON table atomically (a reader never sees a half-written file)."""
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(doc, indent=1) + "\n"))


__all__ = [
    "fingerprint_of", "write_json_table",
]
