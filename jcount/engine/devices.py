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


def place_runs(tree):
    """Put arrays with a leading run axis where ``over_seeds`` leaves its outputs (one
    contiguous shard per device), so that a program's first call sees the same input
    layout as the later ones and compiles once, not twice."""
    if not jax.tree.leaves(tree):            # e.g. plain SGD's empty state
        return tree
    n = jax.tree.leaves(tree)[0].shape[0]
    mesh, n_dev = _seed_mesh(n)
    if n_dev <= 1 or n % n_dev:
        return tree
    return jax.device_put(tree, jax.sharding.NamedSharding(
        mesh, jax.sharding.PartitionSpec("seeds")))


def take_runs(tree, rows):
    """The runs ``rows`` (positions on the leading run axis) of every array of ``tree``,
    placed as ``place_runs`` places them."""
    return place_runs(jax.tree.map(lambda a: a[rows], tree))


def over_seeds(f, xs, shared=(), batch: int | None = None):
    """``f(x, shared)`` for every seed's slice ``x`` of ``xs`` (leading seed axis), in one
    program: seeds sharded over the devices, ``shared`` replicated. A seed count that the
    devices do not divide is padded with copies of the last seed, dropped afterwards."""
    batch = SEED_BATCH if batch is None else batch
    n = jax.tree.leaves(xs)[0].shape[0]
    mesh, n_dev = _seed_mesh(n)
    if n_dev <= 1:
        return _map_seeds(f, xs, shared, batch)
    pad = -n % n_dev
    if pad:
        xs = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]), xs)
    spec = jax.sharding.PartitionSpec("seeds")
    out = jax.shard_map(lambda x, s: _map_seeds(f, x, s, batch), mesh=mesh,
                        in_specs=(spec, jax.sharding.PartitionSpec()), out_specs=spec,
                        check_vma=False)(xs, shared)
    return jax.tree.map(lambda a: a[:n], out) if pad else out
