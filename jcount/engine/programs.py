"""The jitted programs a run calls (architecture.md "The run"): a chunk of ``eval_every``
training iterations of every run as one ``lax.scan``, the evaluation on a test set, the
test images' rendering. Each is written for one run and batched over the run axis
(``devices.over_seeds``); each is cached by what decides its shapes, so the rates (data)
never recompile it."""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import config as config_mod
from jcount.config import Config, NetworkConfig, StageConfig
from jcount.config.checks import ACTIVATIONS
from jcount.engine import evaluation, learning, optim
from jcount.engine.devices import over_seeds, over_seeds_in_place
from jcount.model import encoders, network, padding, puppet
from jcount.scene.skills import COUNTING, SKILLS, skill_id
from jcount.runfolder.metrics import run_lengths
from jcount.scene.layouts import Layouts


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


# What a sweep group may trace per run (``Program.traced``): the activations and the
# Hidden 3 / Hidden 4 widths inside padded arrays; the lengths are the host's (a run
# past its own length is not given to the program), so they decide nothing in it.
TRACED = ("activations", "widths", "lengths")


@dataclass(frozen=True)
class Program:
    """Every static value a training program reads; hashable, it keys the compiled
    program (``make_chunk``), which closes over it alone, so a program cannot read a
    value not declared here. Made by ``program`` from a config and a stage."""
    network: NetworkConfig     # ``network.computed``; the activations at their defaults
                               # where they are traced
    step: learning.Step        # the losses and the optimizer
    skills: tuple[str, ...]    # the fixed sub-batches
    scheduled: bool            # one more counting sub-batch, drawn (Study 3)
    puppet_errors: float       # ``StageConfig.puppet_errors``
    eval_every: int            # iterations per chunk
    train_batches: int
    batch: int | None = None   # how the run axis is batched (``devices.over_seeds``)
    traced: frozenset = frozenset()   # which of TRACED the runs' values set
    ramped: bool = False       # a warm-up (its lengths are each run's values,
                               # ``RunValues.warmup``); False: no step is scaled, so a
                               # stage without one computes what it did before the knob


class NetValues(NamedTuple):
    """The traced network settings of each run (leading run axis), read only where
    ``Program.traced`` says they vary (a sweep group); a study's are its config's."""
    acts: jax.Array          # [R, 3] int32 activations (conv, Hidden 3, Hidden 4), indices
                             # into config.checks.ACTIVATIONS
    widths: jax.Array        # [R, 2] int32 Hidden 3 and Hidden 4 widths inside padded arrays


class RunValues(NamedTuple):
    """Every traced value a training program reads, one row per run (leading run axis):
    made by ``run_values`` from a config and a stage, so a study's runs and a sweep's
    points (each point's own, concatenated) reach the program the same way."""
    etas: jax.Array          # [R, 2] float32 (eta_num, eta_gest), times ``rate_scale``
    lengths: jax.Array       # [R] int32 each run's iterations (Study 3's schedule spans it)
    schedule: jax.Array      # [R, 2, 3] float32 Study 3's schedule (unused without one)
    closed_share: jax.Array  # [R] float32 a mix's share of closed-loop sequences
    warmup: jax.Array        # [R, 2] float32 the stage's warm-up of the shared layers
                             # and of the heads (``StageConfig.shared_warmup``,
                             # ``head_warmup``; 0: none)
    network: NetValues


# The config fields that reach a program as each run's values (``run_values``), by part
# of the config: those the config declares "traced" (``config.VALUES``). A sweep's
# points that differ only in them (and in what only the initialisation reads,
# ``config.INIT_ONLY``) share one program; the widths, too, where they are padded
# (``WIDTH_FIELDS``).
VALUE_FIELDS = config_mod.VALUES
ACTIVATION_FIELDS = VALUE_FIELDS["network"]
WIDTH_FIELDS = ("hidden3", "hidden4")


def program(cfg: Config, stage: StageConfig, *, encoder: str = "local",
            batch: int | None = None, traced: frozenset = frozenset()) -> Program:
    """The training program of ``stage``: what decides it, and nothing else (the rates
    and lengths are ``run_values``), so configs that differ only in traced values (two
    studies, a sweep's points) share one compiled program."""
    traced = frozenset(traced) - {"lengths"}
    step = learning.Step(train_number=stage.train_number, reduction=cfg.reduction,
                         encoder=encoder, feedback=cfg.feedback, optimizer=cfg.optimizer,
                         momentum=cfg.momentum, adam=cfg.adam)
    return Program(_program_network(cfg.network, traced), step, tuple(stage.skills),
                   stage.schedule is not None, stage.puppet_errors, cfg.eval_every,
                   cfg.train_batches, batch, traced,
                   stage.shared_warmup > 0 or stage.head_warmup > 0)


def stage_etas(cfg: Config, stage: StageConfig) -> tuple[float, float]:
    """The stage's (eta_num, eta_gest), times the config's one multiplier of all rates."""
    return stage.eta_num * cfg.rate_scale, stage.eta_gest * cfg.rate_scale


NO_SCHEDULE = ((0.0, 0.0, 1.0),) * 2


def run_values(cfg: Config, stage: StageConfig, n_runs: int,
               lengths: np.ndarray | None = None) -> RunValues:
    """The traced values of ``n_runs`` runs of ``stage`` (each run's own ``lengths``:
    a length search's; else the stage's)."""
    lengths = run_lengths(stage, n_runs) if lengths is None else lengths
    return RunValues(
        etas=_rows(stage_etas(cfg, stage), jnp.float32, n_runs),
        lengths=jnp.asarray(lengths, jnp.int32),
        schedule=_rows(stage.schedule if stage.schedule is not None else NO_SCHEDULE,
                       jnp.float32, n_runs),
        closed_share=_rows(cfg.closed_share, jnp.float32, n_runs),
        warmup=_rows((stage.shared_warmup, stage.head_warmup), jnp.float32, n_runs),
        network=net_values(cfg, n_runs))


def _rows(x, dtype, n_runs: int) -> jax.Array:
    """``x`` as every run's row."""
    return jnp.broadcast_to(jnp.asarray(x, dtype), (n_runs,) + np.shape(x))


def net_values(cfg: Config, n_runs: int) -> NetValues:
    """The config's network settings as every run's (``NetValues``)."""
    net = cfg.network
    acts = [ACTIVATIONS.index(getattr(net, f)) for f in ACTIVATION_FIELDS]
    return NetValues(_rows(acts, jnp.int32, n_runs),
                     _rows([getattr(net, f) for f in WIDTH_FIELDS], jnp.int32, n_runs))


def concat_values(values: list[RunValues]) -> RunValues:
    """Runs of several configs (a sweep group's points) as one program's runs."""
    return jax.tree.map(lambda *a: jnp.concatenate(a), *values)


# The mix's draws (which sequences are closed loop) come from a stream of their own of
# each run's schedule key, so no other draw changes with them.
MIX_STREAM = 0x6D6978


def closed_sequences(key, share, iteration, n_sequences: int) -> jax.Array:
    """Feedback "mix": [n_sequences] bool, each sequence closed loop with probability
    ``share`` at ``iteration``, from the run's key."""
    k = jax.random.fold_in(jax.random.fold_in(key, MIX_STREAM), iteration)
    return jax.random.bernoulli(k, share, (n_sequences,))


def _run_network(net, values: NetValues, traced):
    """The network a run computes, and its update mask (a padded network)."""
    run_net = network.with_activations(net, values.acts) if "activations" in traced else net
    mask = padding.width_mask(net, values.widths) if "widths" in traced else None
    return run_net, mask


def _program_network(net, traced):
    net = network.computed(net)
    return network.shape_only(net) if "activations" in traced else net


@functools.lru_cache(maxsize=32)
def make_chunk(prog: Program):
    """A jitted program: ``prog.eval_every`` training iterations for all runs (a run is a
    seed, or a seed and a length in a length search, or a sweep's grid point and seed).

    Returns ``chunk(params, opt_state, values, scene, train, schedule_keys, start)`` ->
    ``(params, opt_state, losses [R, n, 2], skills [R, n, n_sub])``: every run it is
    given trains the whole chunk (``values.lengths``: each run's own, for Study 3's
    schedule). A run past its own length is not given to it (``training.run_stages``).
    ``params`` and ``opt_state`` are donated: the caller's arrays are deleted."""
    net, traced = prog.network, prog.traced
    fixed = jnp.asarray([skill_id(s) for s in prog.skills], jnp.int32)

    def one_run(state, values: RunValues, scene, train, key, start):
        run_net, mask = _run_network(net, values.network, traced)

        def step(state, it):
            params, opt_state = state
            b = it % prog.train_batches
            lay = Layouts(train.columns[b], train.keys[b])
            skills = fixed
            if prog.scheduled:
                drawn = draw_counting_skill(key, values.schedule, it, values.lengths)
                skills = jnp.concatenate([fixed, drawn[None]])
            closed = None
            if prog.step.feedback == "mix":
                closed = closed_sequences(key, values.closed_share, it,
                                          skills.shape[0] * lay.columns.shape[0])
            batch = learning.Batch(lay, skills)
            hands = None
            if prog.puppet_errors:
                seqs = learning.sequences(batch)
                hands = puppet.training_hands(key, prog.puppet_errors, it,
                                              lay.columns[seqs.layout], seqs.targets)
            params, opt_state, ls = learning.train_step(
                params, opt_state, run_net, scene, batch, values.etas, prog.step,
                grad_mask=mask, closed=closed, puppet_hand=hands,
                scales=learning.ramp(values.warmup, it) if prog.ramped else None)
            return (params, opt_state), (jnp.stack([ls.number, ls.gesture]), skills)

        return jax.lax.scan(lambda s, i: step(s, start + i), state,
                            jnp.arange(prog.eval_every))

    def chunk(params, opt_state, values, scene, train, keys, start):
        def per_run(state, xs, shared):
            v, tr, key = xs
            scene, start = shared
            return one_run(state, v, scene, tr, key, start)
        (params, opt_state), (ls, skills) = over_seeds_in_place(
            per_run, (params, opt_state), (values, train, keys), (scene, start), prog.batch)
        return params, opt_state, ls, skills
    # the runs' networks and optimizer states are donated to the chunk's outputs, so a
    # chunk holds one copy of them, not two (the caller gives arrays of its own:
    # ``training.run_stages``)
    return jax.jit(chunk, donate_argnums=(0, 1))


def init_opt_state(cfg: Config, params):
    """A fresh optimizer state for every run of ``params`` (leading run axis)."""
    opt = optim.of(cfg.optimizer, cfg.momentum)
    return jax.vmap(opt.init)(params)


def make_evaluate(cfg: Config, batch: int | None = None, traced: frozenset = frozenset(),
                  encoder: str = "local"):
    """The evaluation program (``_make_evaluate``); it depends on the network and the
    run's encoder (the one its training program takes, ``program(..., encoder=)``)."""
    if encoder not in encoders.ENCODERS:
        raise ValueError(f"unknown encoder {encoder!r}; known: {encoders.ENCODERS}")
    traced = frozenset(traced) & {"activations", "widths"}
    return _make_evaluate(_program_network(cfg.network, traced), batch, traced, encoder)


@functools.lru_cache(maxsize=32)
def _make_evaluate(net, batch: int | None, traced: frozenset, encoder: str = "local"):
    """A jitted program: accuracies [R, 6, 10, 5] of all runs on a test set, from its
    layouts and its rendered images (``render_tests``); a run whose ``mask`` is False is
    not evaluated (NaN); ``values``: each run's network settings (``net_values``)."""

    def one(params, scene, test, images, on, values):
        run_net, _ = _run_network(net, values, traced)
        nan = jnp.full((len(SKILLS), 10, len(evaluation.METRICS)), jnp.nan, jnp.float32)
        return jax.lax.cond(
            on, lambda: evaluation.evaluate(params, run_net, scene, test, images, encoder),
            lambda: nan)

    def evaluate(params, scene, test, images, mask, values: NetValues):
        return over_seeds(lambda xs, sc: one(xs[0], sc, *xs[1:]),
                          (params, test, images, mask, values), scene, batch)
    return jax.jit(evaluate)


def clear_caches() -> None:
    """Forget the training and evaluation programs made so far (their jitted functions,
    so the next call of each compiles, or reads it back from JAX's persistent cache):
    a count of compiles is then this process's own from here on, whatever ran before."""
    make_chunk.cache_clear()
    _make_evaluate.cache_clear()


@functools.cache
def render_tests():
    """A jitted program: the ball images [R, n, 10, H, W] of every run's test set, drawn
    once per stage and reused at each of its evaluation points."""
    return jax.jit(lambda scene, test: over_seeds(
        lambda t, sc: evaluation.render_test(sc, t), test, scene))
