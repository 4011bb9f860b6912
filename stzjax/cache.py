"""JAX's persistent compilation cache for the CLI, the tests and the benchmarks.

Compiling the ODE solves and the NUTS kernels dominates a cold run (tens of seconds); with the cache a
second run of the same program reads the compiled executables from disk instead.

Where: $STZJAX_CACHE_DIR if set, else $XDG_CACHE_HOME/stzjax/jax (default ~/.cache/stzjax/jax).
Set STZJAX_CACHE_DIR=off (or 0, none, an empty string) to disable it. Delete the folder to clear it;
jax keys every entry by the computation, the jax/jaxlib version and the backend, so a stale entry is
never used for a different program.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENV = "STZJAX_CACHE_DIR"
OFF = ("", "0", "off", "none", "false")
#: Every compile is stored (jax's own default keeps only those over 1 s). numpyro initializes NUTS by running
#: the model op by op under vmap: ~430 small compiles of ~0.1 s each, 40 s of a NUTS start that a threshold
#: never stored (measured on the shipped closed-form calibration: first NUTS call 60 s without them on disk,
#: 17 s with them; the MAP's 13 s became 2 s).
MIN_COMPILE_SECONDS = 0.0


def cache_dir() -> Path | None:
    """The cache folder this process would use, or None when disabled by STZJAX_CACHE_DIR."""
    env = os.environ.get(ENV)
    if env is not None:
        return None if env.strip().lower() in OFF else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "stzjax" / "jax"


def enable_compilation_cache() -> Path | None:
    """Turn on jax's persistent compilation cache at cache_dir() (idempotent); returns the folder or None."""
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache rather than fail
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path


__all__ = ["cache_dir", "enable_compilation_cache"]
