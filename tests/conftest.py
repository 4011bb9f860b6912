"""Test session set-up: float64 (stzjax.configure()), JAX's persistent compilation cache (stzjax.cache), so
that a second run of the suite on the same machine reads compiled solves from disk, and one CPU device per NUTS
chain as the CLI asks for (calibration.nuts.request_host_devices), so the calibrations run their chains in
parallel as a user's do."""

import stzjax

stzjax.configure()  # float64 and equinox's NaN error mode, as the CLI sets them (stzjax.runtime)
from stzjax.cache import enable_compilation_cache
from stzjax.calibration.nuts import request_host_devices

enable_compilation_cache()
request_host_devices(4)
