"""How stzjax compiles, in one place: jax.jit, with the values that choose the program bound by keyword.

A compiled entry point of the library is `compiled(impl, **static)(*arrays)`. impl is a module-level pure function.
Its positional arguments (params, cond, drive levels, times, tolerances: PyTrees of arrays or Python floats) are
traced, so a new value does not recompile (a new shape does). The keywords (the element's kind, a SolverConfig, a
form, a batch width) are static. One jax.jit is made per distinct (impl, static) and kept: a call then costs a dict
lookup (hashing the static values) and jax.jit's C++ dispatch, tens of microseconds. eqx.filter_jit would partition
and hash the arguments on every call instead, about 1 ms (measured on the single-solve benchmark,
benchmarks/speed.py), a sizeable share of one solve.

A function with nothing static is plain `jax.jit` (module level). The calibration layer jits closures over a
ModelSpec once per call: a spec is data, not one of a few static choices, so it does not key this memo.

A static value that cannot be hashed (a SolverConfig holding an array) cannot key the memo. The call then goes
through one eqx.filter_jit per impl that takes the static values as an argument (their arrays traced, the rest
static), so a new array value does not recompile either.
"""

from __future__ import annotations

import functools
import logging

import equinox as eqx
import jax

_COMPILED: dict = {}
log = logging.getLogger("stzjax")

#: release_compiled_code's default: clear JAX's caches once this share of the process's map cap is in use.
MAP_SHARE_RELEASE = 0.5


def compiled(impl, **static):
    """jax.jit(functools.partial(impl, **static)), made once per (impl, static) and reused."""
    key = (impl, tuple(sorted(static.items())))
    try:
        fn = _COMPILED.get(key)
    except TypeError:  # a static value holds an array: it becomes an argument of filter_jit
        return functools.partial(_filter_compiled(impl), static=static)
    if fn is None:
        fn = _COMPILED[key] = jax.jit(functools.partial(impl, **static))
    return fn


@functools.cache
def _filter_compiled(impl):
    return eqx.filter_jit(lambda *args, static: impl(*args, **static))


def map_share() -> float | None:
    """The share of the process's memory-map cap in use (Linux: lines of /proc/self/maps over
    /proc/sys/vm/max_map_count); None where the system has no such cap or does not say."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            cap = int(f.read())
        with open("/proc/self/maps", "rb") as f:
            n = sum(1 for _ in f)
    except (OSError, ValueError):
        return None
    return n / cap if cap > 0 else None


def release_compiled_code(threshold: float = MAP_SHARE_RELEASE) -> bool:
    """Clear JAX's caches (jax.clear_caches) when more than `threshold` of the process's memory-map cap is in use
    (map_share); returns whether it cleared them. Compiled code that is still needed is compiled again on its next
    call (from the persistent cache where enabled), so this changes timings, never results."""
    share = map_share()
    if share is None or share <= threshold:
        return False
    jax.clear_caches()
    after = map_share()
    log.info("compiled code: %.0f %% of the process's memory-map cap was in use; JAX's caches cleared (%s now)",
             100 * share, "unknown" if after is None else f"{100 * after:.0f} %")
    return True


__all__ = ["compiled", "map_share", "release_compiled_code"]
