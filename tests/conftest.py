"""Test configuration: float64 everywhere (jaxdem enables x64 on import too), and a
compilation cache of the session's own for the command-line tests.

The command line turns JAX's persistent compilation cache on for its process
(``jaxdem.config.compile_cache``), so once a CLI test has run, every later jit of the
session reads and writes it.  The user's cache (``~/.cache/jaxdem/xla``) can hold
entries a killed or concurrent process left half written (reading one segfaulted a
run, measured), so the tests point ``JAXDEM_COMPILE_CACHE`` at a fresh folder
unless the caller chose one."""
import os
import tempfile

import jax

os.environ.setdefault("JAXDEM_COMPILE_CACHE", tempfile.mkdtemp(prefix="jaxdem-test-cache-"))

jax.config.update("jax_enable_x64", True)
