"""The process-wide settings jcount's programs are measured with, applied by one explicit
call, ``jcount.configure()``: the CLI, the notebooks and the tests make it first thing.
Importing jcount changes nothing by itself; a library user who skips the call gets the
same results (tested), only more slowly on CPU.

- XLA:CPU flags (read when the CPU backend starts, so set before any computation; a
  flag the user already set in ``XLA_FLAGS`` wins). YNNPACK's fusions of reductions and
  single dots run this model's max pooling and small matmuls several times slower;
  Eigen's own threads are off (one device per core, below: a device's small matmuls are
  faster on one thread than split over cores already busy); copy insertion's region
  analysis lets a training chunk's loop update Hidden 3's weights in place (without it
  XLA copies the 4.6 MB matrix every iteration, 5 % of the training time).
- One CPU device per core (``JCOUNT_DEVICES`` overrides the count): a run shards its
  seeds over the devices.
- Threefry on CPU: JAX lowers its 20 rounds as a rolled loop there; the unrolled form
  other platforms get computes the same bits about 2.4x faster (the camera noise of every
  image is drawn inside the training and evaluation programs). This uses JAX internals
  (the pinned version).

docs/design.md ("Performance") has the measurements behind each."""
from __future__ import annotations

import functools
import os
import warnings

XLA_FLAGS = {"xla_cpu_experimental_ynn_fusion_type": "-reduce,-individual_dot",
             "xla_cpu_multi_thread_eigen": "false",
             "xla_cpu_copy_insertion_use_region_analysis": "true"}


def configure(devices: int | None = None) -> dict:
    """Apply the settings above (again: a no-op) and return what holds: ``xla_flags``
    (the environment variable), ``devices`` (the CPU device count asked for) and
    ``threefry_unrolled``. A setting that can no longer take effect (JAX's CPU backend
    already running, JAX's internals changed) is a warning that says so, not silence."""
    import jax
    flags = os.environ.get("XLA_FLAGS", "")
    for name, value in XLA_FLAGS.items():
        if name not in flags:
            flags = f"{flags} --{name}={value}".strip()
    os.environ["XLA_FLAGS"] = flags
    n = devices if devices is not None else int(
        os.environ.get("JCOUNT_DEVICES", os.cpu_count() or 1))
    n = max(n, 1)
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        if jax.config.jax_num_cpu_devices != n:
            warnings.warn(f"jcount.configure(): JAX's CPU backend is already running with "
                          f"{len(jax.devices('cpu'))} device(s), so the {n} asked for (and "
                          f"the XLA flags) cannot take effect; call it before any JAX "
                          f"computation", RuntimeWarning, stacklevel=2)
    return {"xla_flags": flags, "devices": n, "threefry_unrolled": _unroll_threefry()}


def _unroll_threefry() -> bool:
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as tf
        mlir.register_lowering(tf.threefry2x32_p, tf._threefry2x32_lowering_rule,
                               platform="cpu")
        return True
    except (ImportError, AttributeError) as e:
        warnings.warn(f"jcount.configure(): the unrolled threefry lowering is unavailable "
                      f"with this JAX ({e}); random numbers are the same, drawn more "
                      f"slowly", RuntimeWarning, stacklevel=3)
        return False


@functools.cache
def _malloc_trim():
    """glibc's ``malloc_trim``, or None where the C library has none (macOS, musl)."""
    import ctypes
    import ctypes.util
    try:
        trim = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_freed_memory() -> bool:
    """Give the system back the memory the C allocator keeps after XLA frees it (glibc's
    ``malloc_trim(0)``: the free pages of every arena, not only each heap's top); False
    where the C library has no such call. XLA:CPU takes its buffers from ``malloc``,
    whose arenas keep what was freed for their next allocations: a training's resident
    set ran 1.2-2 GB over its live arrays (architecture.md "Memory"). It changes no
    result, only where the next allocation's pages come from."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
