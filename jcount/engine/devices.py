"""The run axis over the devices: ``over_seeds`` maps a per-run function over a leading
run axis inside one program, sharded one contiguous block per device."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


# one contiguous shard per device (``jcount`` makes one CPU device per core, see
# ``jcount.configure()``), and each device maps over its seeds: ``lax.map`` one at a time
# (None), or ``jax.vmap`` over groups of this many. Measured on 2 CPU cores
# (docs/design.md): one device per core running one seed at a time is fastest; XLA's
# small matmuls gain little from its own threads, and vmap's batched temporaries do not
# fit the caches. Results agree either way (tested).
SEED_BATCH: int | None = None


def _map_seeds(f, xs, shared, batch):
    n = jax.tree.leaves(xs)[0].shape[0]
    g = lambda x: f(x, shared)
    if batch is None or batch <= 1:
        return jax.lax.map(g, xs)
    if batch >= n:
        return jax.vmap(g)(xs)
    return jax.lax.map(g, xs, batch_size=batch)


def _seed_mesh(n: int):
    devices = jax.devices()
    n_dev = min(len(devices), n)
    return jax.sharding.Mesh(np.asarray(devices[:n_dev]), ("seeds",)), n_dev


def _run_sharding(tree):
    """Where ``place_runs`` puts ``tree``'s arrays (leading run axis): one contiguous
    shard per device; None where they stay as they are (no arrays, one device, or a
    run count the devices do not divide)."""
    if not jax.tree.leaves(tree):            # e.g. plain SGD's empty state
        return None
    n = jax.tree.leaves(tree)[0].shape[0]
    mesh, n_dev = _seed_mesh(n)
    if n_dev <= 1 or n % n_dev:
        return None
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seeds"))


def place_runs(tree):
    """Put arrays with a leading run axis where ``over_seeds`` leaves its outputs (one
    contiguous shard per device), so that a program's first call sees the same input
    layout as the later ones and compiles once, not twice. Numpy arrays go to their
    shards straight from the host."""
    sharding = _run_sharding(tree)
    if sharding is None:
        return jax.tree.map(jnp.asarray, tree)
    return jax.device_put(tree, sharding)


def make_runs(f, *args):
    """``f(*args)``, a tree of arrays with a leading run axis, made where ``place_runs``
    puts them: one program writes each output in its shards. A fresh state made on one
    device and then placed (an optimizer's zeros, a copy of the networks) is held
    twice for a moment: at a length-search program's start that was the peak of the
    whole paper (``experiments/memory_phases.py``)."""
    return jax.jit(f, out_shardings=_run_sharding(jax.eval_shape(f, *args)))(*args)


def take_runs(tree, rows):
    """The runs ``rows`` (positions on the leading run axis) of every array of ``tree``,
    placed as ``place_runs`` places them."""
    return place_runs(jax.tree.map(lambda a: a[rows], tree))


def _map_in_place(f, state, xs, shared):
    """``f(state_i, x_i, shared) -> (state_i', y_i)`` for each run ``i``, one at a time, in
    a loop that carries every run's ``state`` and writes each run's new state over its
    old one (``lax.map`` would hold its input and its output of every run's state, two
    copies; here the program's donated input is its output)."""
    n = jax.tree.leaves(state)[0].shape[0]
    take = lambda t, i: jax.tree.map(
        lambda a: jax.lax.dynamic_index_in_dim(a, i, 0, keepdims=False), t)
    put = lambda t, v, i: jax.tree.map(
        lambda a, b: jax.lax.dynamic_update_index_in_dim(a, b, i, 0), t, v)
    y_one = jax.eval_shape(lambda s, x: f(s, x, shared)[1], take(state, 0), take(xs, 0))
    ys = jax.tree.map(lambda y: jnp.zeros((n,) + y.shape, y.dtype), y_one)

    def body(i, carry):
        state, ys = carry
        s, y = f(take(state, i), take(xs, i), shared)
        return put(state, s, i), put(ys, y, i)
    return jax.lax.fori_loop(0, n, body, (state, ys))


def _sharded(run, args, shared):
    """``run(args, shared)`` on each device's contiguous block of the leading run axis of
    ``args``, in one program, ``shared`` replicated. A run count that the devices do not
    divide is padded with copies of the last run, dropped afterwards."""
    n = jax.tree.leaves(args)[0].shape[0]
    mesh, n_dev = _seed_mesh(n)
    if n_dev <= 1:
        return run(args, shared)
    pad = -n % n_dev
    if pad:
        args = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]),
                            args)
    spec = jax.sharding.PartitionSpec("seeds")
    out = jax.shard_map(run, mesh=mesh, in_specs=(spec, jax.sharding.PartitionSpec()),
                        out_specs=spec, check_vma=False)(args, shared)
    return jax.tree.map(lambda a: a[:n], out) if pad else out


def over_seeds(f, xs, shared=(), batch: int | None = None):
    """``f(x, shared)`` for every seed's slice ``x`` of ``xs`` (leading seed axis), in one
    program: seeds sharded over the devices (``_sharded``), ``shared`` replicated."""
    batch = SEED_BATCH if batch is None else batch
    return _sharded(lambda x, s: _map_seeds(f, x, s, batch), xs, shared)


def over_seeds_in_place(f, state, xs, shared=(), batch: int | None = None):
    """``f(state_i, x_i, shared) -> (state_i', y_i)`` for every seed, as ``over_seeds``
    maps it, returning ``(states, ys)``; one seed at a time (``batch`` None or 1), every
    seed's new state is written over its old one (``_map_in_place``), so a program that
    donates ``state`` holds it once."""
    batch = SEED_BATCH if batch is None else batch
    if batch is None or batch <= 1:
        run = lambda a, s: _map_in_place(f, a[0], a[1], s)
    else:
        run = lambda a, s: _map_seeds(lambda x, sh: f(x[0], x[1], sh), a, s, batch)
    return _sharded(run, (state, xs), shared)
