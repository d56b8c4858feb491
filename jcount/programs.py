"""The jitted programs a run calls (design.md "The run"): a chunk of ``eval_every``
training iterations of every run as one ``lax.scan``, the evaluation on a test set, the
test images' rendering. Each is written for one run and batched over the run axis
(``devices.over_seeds``); each is cached by what decides its shapes, so the rates (data)
never recompile it."""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jcount import config as config_mod
from jcount import evaluation, learning, network, padding, puppet
from jcount.config import Config, StageConfig
from jcount.devices import over_seeds
from jcount.scene.layouts import Layouts
from jcount.skills import COUNTING, SKILLS, skill_id


def schedule_probs(schedule: jax.Array, iteration, length) -> jax.Array:
    """Study 3: (count_point, count_nopoint, puppet) probabilities at ``iteration`` of a
    training of ``length`` iterations; progress s = iteration / (length - 1) in [0, 1], so
    the first iteration draws from ``schedule[0]`` and the last from ``schedule[1]``."""
    s = iteration / jnp.maximum(length - 1, 1)
    return (1.0 - s) * schedule[0] + s * schedule[1]


def draw_counting_skill(key, schedule, iteration, length):
    """Study 3: the counting sub-batch's skill id at ``iteration`` of a training of
    ``length`` iterations, drawn from ``schedule_probs`` with the run's key."""
    counting = jnp.asarray([skill_id(s) for s in COUNTING], jnp.int32)
    p = schedule_probs(schedule, iteration, length)
    return counting[jax.random.choice(jax.random.fold_in(key, iteration), 3, p=p)]


class Knobs(NamedTuple):
    """Per-run network settings that a sweep traces, so that grid points differing in
    them share one program (leading run axis). A study passes its config's own."""
    acts: jax.Array      # [R, 3] int32 activations (conv, Hidden 3, Hidden 4), indices
                         # into config.ACTIVATIONS
    widths: jax.Array    # [R, 2] int32 Hidden 3 and Hidden 4 widths inside padded arrays
    closed_share: jax.Array  # [R] float32 a mix's share of closed-loop sequences
                             # (``Config.closed_share``; read only with feedback "mix")


def config_knobs(cfg: Config, n_runs: int) -> Knobs:
    net = cfg.network
    acts = [config_mod.ACTIVATIONS.index(a) for a in
            (net.conv_activation, net.hidden3_activation, net.hidden4_activation)]
    return Knobs(jnp.tile(jnp.asarray(acts, jnp.int32), (n_runs, 1)),
                 jnp.tile(jnp.asarray([net.hidden3, net.hidden4], jnp.int32), (n_runs, 1)),
                 jnp.full((n_runs,), cfg.closed_share, jnp.float32))


# The mix's draws (which sequences are closed loop) come from a stream of their own of
# each run's schedule key, so no other draw changes with them.
MIX_STREAM = 0x6D6978


def closed_sequences(key, share, iteration, n_sequences: int) -> jax.Array:
    """Feedback "mix": [n_sequences] bool, each sequence closed loop with probability
    ``share`` at ``iteration``, from the run's key."""
    k = jax.random.fold_in(jax.random.fold_in(key, MIX_STREAM), iteration)
    return jax.random.bernoulli(k, share, (n_sequences,))


# What a sweep group may trace per run (``make_chunk``'s ``traced``).
TRACED = ("activations", "widths", "lengths")


def _run_network(net, knobs: Knobs, traced):
    """The network a run computes, and its update mask (a padded network)."""
    run_net = network.with_activations(net, knobs.acts) if "activations" in traced else net
    mask = padding.width_mask(net, knobs.widths) if "widths" in traced else None
    return run_net, mask


def _program_network(net, traced):
    net = network.computed(net)
    return network.shape_only(net) if "activations" in traced else net


def make_chunk(cfg: Config, stage: StageConfig, encoder: str = "local",
               batch: int | None = None, traced: frozenset = frozenset()):
    """The training program of ``stage`` (``_make_chunk``), keyed by what decides it: the
    rates are data, so configs that differ only in them (two studies, a sweep's points)
    share one compiled program. Per-run lengths are the host's (``training.run_stages``
    gives the program only the runs still training), so they decide nothing here."""
    traced = frozenset(traced) - {"lengths"}
    cfg = Config(network=_program_network(cfg.network, traced), reduction=cfg.reduction,
                 eval_every=cfg.eval_every, train_batches=cfg.train_batches,
                 feedback=cfg.feedback, optimizer=cfg.optimizer, momentum=cfg.momentum)
    stage = dataclasses.replace(stage, name="", iterations=cfg.eval_every, eta_num=0.0,
                                eta_gest=0.0, lengths=(), refine=0, lengths_per_program=0,
                                search_curves="all", extra_sets_every_point=False)
    return _make_chunk(cfg, stage, encoder, batch, frozenset(traced))


@functools.lru_cache(maxsize=32)
def _make_chunk(cfg: Config, stage: StageConfig, encoder: str, batch: int | None,
                traced: frozenset):
    """A jitted program: ``eval_every`` training iterations of ``stage`` for all runs (a
    run is a seed, or a seed and a length in a length search, or a sweep's grid point and
    seed; ``batch``: how the run axis is batched, see ``over_seeds``). ``traced``: which
    of ``TRACED`` the runs' ``Knobs`` set (a sweep group); else the config's.

    Returns ``chunk(params, opt_state, scene, train, start, etas, schedule_keys,
    schedule, lengths, knobs)`` -> ``(params, opt_state, losses [R, n, 2], skills [R, n,
    n_sub])``: every run it is given trains the whole chunk (``lengths``: each run's own,
    for Study 3's schedule). A run past its own length is not given to it
    (``training.run_stages``)."""
    net, n_train = cfg.network, cfg.train_batches
    fixed = jnp.asarray([skill_id(s) for s in stage.skills], jnp.int32)

    def one_run(state, scene, train, start, etas, key, schedule, length, knobs):
        run_net, mask = _run_network(net, knobs, traced)

        def step(state, it):
            params, opt_state = state
            b = it % n_train
            lay = Layouts(train.columns[b], train.keys[b])
            skills = fixed
            if stage.schedule is not None:
                drawn = draw_counting_skill(key, schedule, it, length)
                skills = jnp.concatenate([fixed, drawn[None]])
            closed = None
            if cfg.feedback == "mix":
                closed = closed_sequences(key, knobs.closed_share, it,
                                          skills.shape[0] * lay.columns.shape[0])
            batch = learning.Batch(lay, skills)
            hands = None
            if stage.puppet_errors:
                seqs = learning.sequences(batch)
                hands = puppet.training_hands(key, stage.puppet_errors, it,
                                              lay.columns[seqs.layout], seqs.targets)
            params, opt_state, ls = learning.train_step(
                params, opt_state, run_net, scene, batch, etas,
                train_number=stage.train_number, reduction=cfg.reduction, encoder=encoder,
                grad_mask=mask, optimizer=cfg.optimizer, momentum=cfg.momentum,
                feedback=cfg.feedback, closed=closed, puppet_hand=hands)
            return (params, opt_state), (jnp.stack([ls.number, ls.gesture]), skills)

        return jax.lax.scan(lambda s, i: step(s, start + i), state,
                            jnp.arange(cfg.eval_every))

    def chunk(params, opt_state, scene, train, start, etas, keys, schedule, lengths, knobs):
        def per_run(xs, shared):
            p, o, tr, eta, key, length, kn = xs
            scene, start, schedule = shared
            return one_run((p, o), scene, tr, start, eta, key, schedule, length, kn)
        (params, opt_state), (ls, skills) = over_seeds(
            per_run, (params, opt_state, train, etas, keys, lengths, knobs),
            (scene, start, schedule), batch)
        return params, opt_state, ls, skills
    return jax.jit(chunk)


def init_opt_state(cfg: Config, params):
    """A fresh optimizer state for every run of ``params`` (leading run axis)."""
    return jax.vmap(lambda p: learning.init_opt_state(p, cfg.optimizer, cfg.momentum))(params)


def make_evaluate(cfg: Config, batch: int | None = None, traced: frozenset = frozenset()):
    """The evaluation program (``_make_evaluate``); it depends on the network alone."""
    traced = frozenset(traced) & {"activations", "widths"}
    return _make_evaluate(_program_network(cfg.network, traced), batch, traced)


@functools.lru_cache(maxsize=32)
def _make_evaluate(net, batch: int | None, traced: frozenset):
    """A jitted program: accuracies [R, 6, 10, 5] of all runs on a test set, from its
    layouts and its rendered images (``render_tests``); a run whose ``mask`` is False is
    not evaluated (NaN)."""

    def one(params, scene, test, images, on, knobs):
        run_net, _ = _run_network(net, knobs, traced)
        nan = jnp.full((len(SKILLS), 10, len(evaluation.METRICS)), jnp.nan, jnp.float32)
        return jax.lax.cond(
            on, lambda: evaluation.evaluate(params, run_net, scene, test, images),
            lambda: nan)

    def evaluate(params, scene, test, images, mask, knobs):
        return over_seeds(lambda xs, sc: one(xs[0], sc, *xs[1:]),
                          (params, test, images, mask, knobs), scene, batch)
    return jax.jit(evaluate)


@functools.cache
def render_tests():
    """A jitted program: the ball images [R, n, 10, H, W] of every run's test set, drawn
    once per stage and reused at each of its evaluation points."""
    return jax.jit(lambda scene, test: over_seeds(
        lambda t, sc: evaluation.render_test(sc, t), test, scene))
