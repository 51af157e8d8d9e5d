"""Process-wide defaults: all local cores, the fastest measured way, and a compile cache.

Contract
--------
* :func:`configure_cpu` runs when :mod:`jaxdem` is imported (unless the
  environment sets ``JAXDEM_AUTOCONFIG=0``) and only while JAX's backend has not
  started (it changes nothing once an array exists).  It asks for one CPU host
  device per core (``jax_num_cpu_devices``) and turns XLA:CPU's intra-op
  threading off (``XLA_FLAGS``: ``--xla_cpu_multi_thread_eigen=false``); a
  user's own setting of either is kept.  (The often quoted
  ``intra_op_parallelism_threads=1`` is not an XLA flag: a bare word in
  ``XLA_FLAGS`` makes XLA ignore every flag after it.)
  :func:`jaxdem.simulate` and ``jaxdem bench`` then split the replicas over
  all local devices by default.  Why: the event loop is ~30 small kernels per
  event; with one device XLA's thread pool spreads them over both cores and
  they slow each other down.  Measured on the 2-core CI machine (N = 64,
  nu = 0.6, 512 replicas, float64): one device with the thread pool 0.85 M
  collisions/s, one device pinned to one core 1.6 M, two devices with the pool
  2.1 M, two devices without it 3.2 M (the README has the current numbers).
* :func:`compile_cache` points JAX's persistent compilation cache at a
  directory (default ``$XDG_CACHE_HOME/jaxdem/xla`` or ``~/.cache/jaxdem/xla``;
  ``JAXDEM_COMPILE_CACHE=off`` or a path overrides it).  The command line uses
  it by default (``--compile-cache``); the Python API leaves JAX's own setting.
"""

from __future__ import annotations

import os

__all__ = ["configure_cpu", "compile_cache", "default_cache_dir", "FAST_XLA_FLAGS",
           "AUTOCONFIG_ENV", "CACHE_ENV"]

#: XLA:CPU flags of the fast configuration (one thread per host device).
FAST_XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false",)
#: Environment variable that turns the import-time configuration off ("0").
AUTOCONFIG_ENV = "JAXDEM_AUTOCONFIG"
#: Environment variable for the compilation cache of the command line ("off" or a path).
CACHE_ENV = "JAXDEM_COMPILE_CACHE"


def configure_cpu(devices: int | None = None) -> bool:
    """One CPU host device per core (or ``devices``) and no intra-op threading.

    Returns True if it took effect, False if JAX's backend had already started
    (then nothing is changed).  Must run before the first JAX operation.
    """
    import jax

    flags = os.environ.get("XLA_FLAGS", "")
    count = devices if devices is not None else (os.cpu_count() or 1)
    user_count = "xla_force_host_platform_device_count" in flags
    try:
        # (with the user's own device count in XLA_FLAGS, re-setting the current
        # value changes nothing and only tells whether the backend is up)
        jax.config.update("jax_num_cpu_devices",
                          jax.config.jax_num_cpu_devices if user_count else int(count))
    except RuntimeError:
        return False                      # the backend is up: leave it as it is
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = " ".join([flags] + list(FAST_XLA_FLAGS)).strip()
    return True


def default_cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxdem", "xla")


def compile_cache(path: str | None = None) -> str | None:
    """Use JAX's persistent compilation cache in ``path`` (None: the environment's
    ``JAXDEM_COMPILE_CACHE``, else :func:`default_cache_dir`; "off": none).

    Returns the directory in use, or None.  Every compilation is cached (no
    minimum compile time), since a scene's compile (1-4 s) is what a repeated
    command pays."""
    import jax

    if path is None:
        path = os.environ.get(CACHE_ENV) or default_cache_dir()
    if path.lower() in ("off", "none", "0", ""):
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None                       # an unwritable cache is no reason to fail a run
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
