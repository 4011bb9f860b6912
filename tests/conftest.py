"""Test session set-up: float64 (import stzjax) and JAX's persistent compilation cache (stzjax.cache), so
that a second run of the suite on the same machine reads compiled solves from disk."""

import stzjax  # noqa: F401  (turns on float64)
from stzjax.cache import enable_compilation_cache

enable_compilation_cache()
