"""Test configuration: float64 everywhere (jaxdem enables x64 on import too); a
compilation cache of the session's own for the command-line tests; compiled
programs released after each test module.

* The command line turns JAX's persistent compilation cache on for its process
  (``jaxdem.config.compile_cache``), so once a CLI test has run, every later jit of
  the session reads and writes it.  The user's cache (``~/.cache/jaxdem/xla``) can
  hold entries a killed or concurrent process left half written (reading one
  segfaulted a run, measured), so the tests point ``JAXDEM_COMPILE_CACHE`` at a fresh
  folder unless the caller chose one, one folder per worker when pytest-xdist runs
  the modules in parallel (``-n``; each worker takes whole files, ``--dist loadfile``,
  so a module's tests still share its compiled programs).
* Every compiled program keeps ~85 memory maps of JIT code alive while anything
  holds it (jax's caches, ``driver.batched``, ``engine._functions_for``,
  ``sharding.sharded``).  A whole session compiles hundreds of programs and ran into
  the kernel's 65 530 maps per process (a segfault inside XLA's compile, measured),
  so after a module the programs are let go once the process holds more than
  ``MAPS_TO_RELEASE`` maps (not always: the next modules would compile again what
  they share, minutes over a session).
"""
import gc
import os
import tempfile

import jax
import pytest

#: Set when this session (not its caller) chose the cache folder.
_OWN_CACHE = "JAXDEM_TEST_OWN_CACHE"
_worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
if "JAXDEM_COMPILE_CACHE" not in os.environ or os.environ.get(_OWN_CACHE) not in (None, _worker):
    # One folder per pytest-xdist worker: two processes writing one cache at once is
    # what left the half-written entries described above.
    os.environ["JAXDEM_COMPILE_CACHE"] = tempfile.mkdtemp(prefix=f"jaxdem-test-cache-{_worker}-")
    os.environ[_OWN_CACHE] = _worker

jax.config.update("jax_enable_x64", True)


#: Memory maps of this process above which a finished module's programs are released.
MAPS_TO_RELEASE = 30_000


def _maps() -> int:
    try:
        with open(f"/proc/{os.getpid()}/maps") as fh:
            return sum(1 for _ in fh)
    except OSError:        # not Linux: no such limit to watch
        return 0


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    yield
    if _maps() < MAPS_TO_RELEASE:
        return
    from jaxdem import driver, engine, sharding

    driver.batched.cache_clear()
    engine._functions_for.cache_clear()
    sharding.sharded.cache_clear()
    jax.clear_caches()
    gc.collect()
