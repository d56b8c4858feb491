"""Each seed's keys and data (paper, "Training dataset"; architecture.md "The run"): its
network initialisation, its training set and each stage's fresh test sets, all from
``PRNGKey(seed)`` alone."""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jcount.config import Config
from jcount.model import network
from jcount.runfolder.metrics import TEST_SETS
from jcount.scene import layouts
from jcount.scene.layouts import Layouts


class SeedKeys(NamedTuple):
    init: jax.Array       # [S, 2] network initialisation
    train: jax.Array      # [S, 2] training set
    test: jax.Array       # [S, 2] test sets (folded with the stage)
    schedule: jax.Array   # [S, 2] Study 3's skill draws (folded with the iteration)


def seed_keys(seeds) -> SeedKeys:
    """Each seed's keys, from ``PRNGKey(seed)`` alone: seed i is the same run whichever
    other seeds share its program."""
    roots = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))
    k = jax.vmap(lambda r: jax.random.split(r, 4))(roots)                 # [S, 4, 2]
    return SeedKeys(*(k[:, i] for i in range(4)))


def training_sets(cfg: Config, keys: SeedKeys) -> Layouts:
    """[S, train_batches, 10, 11]."""
    return _training_sets_fn(cfg.train_batches)(keys.train)


@functools.lru_cache(maxsize=8)
def _training_sets_fn(n: int):
    return jax.jit(jax.vmap(lambda k: layouts.dataset(k, n, "all")))


def test_sets(cfg: Config, keys: SeedKeys, stage_index: int) -> dict[str, Layouts]:
    """Fresh test sets of a stage (paper: "in each training session, we also produce a
    test set"): name -> [S, test_batches, 10, 11]."""
    return _test_sets_fn(cfg.test_batches)(keys.test, jnp.uint32(stage_index))


@functools.lru_cache(maxsize=8)
def _test_sets_fn(n: int):
    def one(k, stage_index):
        k = jax.random.fold_in(k, stage_index)
        ks = jax.random.split(k, len(TEST_SETS))
        return {name: layouts.dataset(ks[i], n, name) for i, name in enumerate(TEST_SETS)}
    return jax.jit(jax.vmap(one, (0, None)))


def init_params(cfg: Config, keys: SeedKeys):
    return _init_fn(network.shape_only(cfg.network))(keys.init)


@functools.lru_cache(maxsize=64)
def _init_fn(net):
    """One compiled initialisation per network shape (a sweep initialises many points)."""
    return jax.jit(jax.vmap(lambda k: network.init_params(k, net)))
