"""Fixtures shared by the test modules; the process-wide settings jcount is measured with
(``jcount.configure()``), before any test computes."""
import atexit
import os
import shutil
import tempfile

import jax
import pytest

import jcount
from jcount.scene import render

# The tests' programs are compiled with LLVM's optimisation off
# (``xla_backend_optimization_level=0``; XLA's own HLO passes, fusion included, still
# run): most of the suite's time is compiling tiny programs that then run a few
# iterations, and two slow tests took 39 % less time so (results/evidence/suite.md).
# Every path a test compares is compiled alike, and every tolerance is a float32 bound,
# not one compiler's rounding. A user's own XLA_FLAGS still win.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_backend_optimization_level=0").strip()
jcount.configure()
# Each program compiles once per test session: a program that another test (or a Ray
# worker of this session's cluster, which inherits the variable) compiled already is
# read back from this folder instead, the same executable. The folder is the session's
# own, so no session reads another's programs.
_PROGRAMS = tempfile.mkdtemp(prefix="jcount-test-programs-")
atexit.register(shutil.rmtree, _PROGRAMS, ignore_errors=True)
os.environ.update(JAX_COMPILATION_CACHE_DIR=_PROGRAMS,
                  JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5",
                  JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")
jax.config.update("jax_compilation_cache_dir", _PROGRAMS)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
# The network cache of a test that names none (``$JCOUNT_CACHE``) is the session's own
# too, never the user's: what a test trains is not left in ``~/.cache/jcount``, and two
# test sessions side by side never meet at a pre-training's lock.
_NETWORKS = tempfile.mkdtemp(prefix="jcount-test-cache-")
atexit.register(shutil.rmtree, _NETWORKS, ignore_errors=True)
os.environ["JCOUNT_CACHE"] = _NETWORKS
# Checkpoint after every chunk, as the kills of the resume tests expect (a run's default
# is every 5 minutes: training.CHECKPOINT_EVERY_S); Ray workers started here inherit it.
os.environ["JCOUNT_CHECKPOINT_EVERY_S"] = "0"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A fresh ``$JCOUNT_CACHE`` (pre-trained networks, checkpoints) for the module."""
    old = os.environ.get("JCOUNT_CACHE")
    path = tmp_path_factory.mktemp("cache")
    os.environ["JCOUNT_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("JCOUNT_CACHE")
    else:
        os.environ["JCOUNT_CACHE"] = old


@pytest.fixture(scope="module")
def scene():
    """The scene every learning test draws its images in."""
    return render.make_scene()
