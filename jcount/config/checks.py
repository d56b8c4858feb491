"""A config's checks (``validate``, called by ``Config`` itself): every field in its range
or among its choices, before any compile; an error names the field."""
from __future__ import annotations

import math

from jcount import JcountError
from jcount.scene.skills import SKILLS
from jcount.scene import camera
from jcount.scene.postures import TARGET_SCALINGS
from jcount.scene.render import RENDERINGS

ACTIVATIONS = ("relu", "tanh", "sigmoid")
REDUCTIONS = ("sum", "mean")
FEEDBACKS = ("closed", "teacher", "mix")
OPTIMIZERS = ("sgd", "adam")
SCALES = ("quick", "paper")
SEARCH_CURVES = ("all", "chosen")
SEARCH_STRATEGIES = ("grid", "bisect")


def fail(where: str, message: str):
    raise JcountError(f"config {where}: {message}")


def _check_int(where: str, value, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        fail(where, f"must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        rng = f">= {low}" if high is None else f"in {low}..{high}"
        fail(where, f"must be {rng}, got {value}")


def _check_rate(where: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(where, f"must be a number, got {value!r}")
    if not math.isfinite(value) or value < 0:
        fail(where, f"must be a finite number >= 0, got {value}")


def _check_number(where: str, value, low: float, high: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or not low <= value <= high:
        fail(where, f"must be a finite number in {low:g}..{high:g}, got {value!r}")


def _check_choice(where: str, value, choices) -> None:
    if value not in choices:
        fail(where, f"must be one of {', '.join(choices)}, got {value!r}")


def _check_network(net) -> None:
    _check_int("network.filters", net.filters, 1, 1024)
    _check_int("network.kernel", net.kernel, 1, min(camera.HEIGHT, camera.WIDTH))
    _check_int("network.pool", net.pool, 1, 16)
    _check_int("network.hidden3", net.hidden3, 1, 100_000)
    _check_int("network.hidden4", net.hidden4, 1, 100_000)
    for name in ("conv_activation", "hidden3_activation", "hidden4_activation"):
        _check_choice(f"network.{name}", getattr(net, name), ACTIVATIONS)
    _check_number("network.conv_bias_init", net.conv_bias_init, -10, 10)
    _check_number("network.trigger_init_scale", net.trigger_init_scale, 0, 100)
    _check_number("network.trigger_value", net.trigger_value, 0, 100)
    if net.trigger_value == 0:
        fail("network.trigger_value", "must be > 0: at 0 the triggers say nothing")
    if min(net.pooled_shape()) < 1:
        fail("network.pool", f"pool {net.pool} leaves no pixels after a "
                              f"{net.kernel} x {net.kernel} convolution")


def _check_stage(where: str, stage, eval_every: int) -> None:
    if not isinstance(stage.skills, tuple) or not all(isinstance(s, str) for s in stage.skills):
        fail(f"{where}.skills", f"must be a list of skill names, got {stage.skills!r}")
    for s in stage.skills:
        if s not in SKILLS:
            fail(f"{where}.skills", f"unknown skill {s!r}; known: {', '.join(SKILLS)}")
    if len(set(stage.skills)) != len(stage.skills):
        fail(f"{where}.skills", f"a skill is listed twice: {list(stage.skills)}")
    if stage.n_sub_batches == 0:
        fail(f"{where}.skills", "a stage must train at least one skill")
    _check_int(f"{where}.iterations", stage.iterations, 1, 10_000_000)
    if stage.iterations % eval_every:
        fail(f"{where}.iterations", f"must be a multiple of eval_every ({eval_every}), "
                                     f"got {stage.iterations}")
    _check_rate(f"{where}.eta_num", stage.eta_num)
    _check_rate(f"{where}.eta_gest", stage.eta_gest)
    if not stage.train_number and stage.eta_num:
        fail(f"{where}.eta_num", f"a stage that does not train the Number layer "
                                  f"(train_number = false) trains on the gesture loss "
                                  f"alone: eta_num must be 0, got {stage.eta_num}")
    if stage.schedule is not None:
        if len(stage.schedule) != 2:
            fail(f"{where}.schedule", "must be two probability triples (start, end)")
        for end, probs in zip(("start", "end"), stage.schedule):
            if len(probs) != 3:
                fail(f"{where}.schedule", f"{end}: needs 3 probabilities (count_point, "
                                           f"count_nopoint, puppet), got {list(probs)}")
            for p in probs:
                _check_rate(f"{where}.schedule ({end})", p)
            if abs(sum(probs) - 1.0) > 1e-6:
                fail(f"{where}.schedule", f"{end} probabilities must sum to 1, "
                                           f"got {list(probs)} (sum {sum(probs):g})")
    _check_rate(f"{where}.puppet_errors", stage.puppet_errors)
    if stage.puppet_errors > 1:
        fail(f"{where}.puppet_errors", f"is a probability: must be in 0..1, got "
                                        f"{stage.puppet_errors}")
    if stage.puppet_errors and "puppet" not in stage.skills and stage.schedule is None:
        fail(f"{where}.puppet_errors", "makes the puppet err: the stage trains no puppet "
                                        "sequences (skills or a schedule)")
    # a warm-up may outlast its stage (a shortened protocol's): its ramp then never ends
    _check_int(f"{where}.shared_warmup", stage.shared_warmup, 0)
    _check_int(f"{where}.head_warmup", stage.head_warmup, 0)
    if stage.search is not None:
        _check_search(f"{where}.search", stage, eval_every)


def _check_search(where: str, stage, eval_every: int) -> None:
    search = stage.search
    if not isinstance(search.lengths, tuple):
        fail(f"{where}.lengths", f"must be a list of iteration counts, got {search.lengths!r}")
    if not search.lengths:
        fail(f"{where}.lengths", "a length search needs lengths")
    if stage.schedule is None:
        fail(f"{where}.lengths", "a length search needs a schedule (Study 3)")
    for length in search.lengths:
        _check_int(f"{where}.lengths", length, 1, 10_000_000)
        if length % eval_every:
            fail(f"{where}.lengths", f"every length must be a multiple of eval_every "
                                      f"({eval_every}), got {length}")
    if list(search.lengths) != sorted(set(search.lengths)):
        fail(f"{where}.lengths", f"must be distinct and increasing, got "
                                  f"{list(search.lengths)}")
    if search.lengths[-1] != stage.iterations:
        fail(f"{where}.lengths", f"the longest length ({search.lengths[-1]}) must equal "
                                  f"iterations ({stage.iterations})")
    _check_int(f"{where}.per_program", search.per_program, 0, 10_000)
    _check_int(f"{where}.refine", search.refine, 0, 10_000_000)
    if search.refine:
        if len(search.lengths) < 2:
            fail(f"{where}.refine", "refines a length search: needs at least two lengths")
        if search.refine % eval_every:
            fail(f"{where}.refine", f"must be a multiple of eval_every ({eval_every}), "
                                     f"got {search.refine}")
        gap = min(b - a for a, b in zip(search.lengths, search.lengths[1:]))
        if search.refine >= gap:
            fail(f"{where}.refine", f"must be finer than the coarse lengths' smallest gap "
                                     f"({gap}), got {search.refine}")
    if search.curves not in SEARCH_CURVES:
        fail(f"{where}.curves", f"must be one of {list(SEARCH_CURVES)}, got "
                                 f"{search.curves!r}")
    if search.strategy not in SEARCH_STRATEGIES:
        fail(f"{where}.strategy", f"must be one of {list(SEARCH_STRATEGIES)}, got "
                                   f"{search.strategy!r}")


def validate(cfg) -> None:
    """Raise ``JcountError`` naming the first bad field of ``cfg``."""
    _check_network(cfg.network)
    _check_int("eval_every", cfg.eval_every, 1, 100_000)
    _check_int("train_batches", cfg.train_batches, 1, 1_000_000)
    _check_int("test_batches", cfg.test_batches, 1, 100_000)
    _check_int("study", cfg.study, 0, 3)
    _check_choice("reduction", cfg.reduction, REDUCTIONS)
    _check_choice("feedback", cfg.feedback, FEEDBACKS)
    _check_rate("closed_share", cfg.closed_share)
    if cfg.closed_share > 1:
        fail("closed_share", f"is a probability, must be in [0, 1], got {cfg.closed_share}")
    if cfg.closed_share and cfg.feedback != "mix":
        fail("closed_share", f"is the mix's share of closed-loop sequences; it needs "
                              f"feedback = \"mix\" (got feedback {cfg.feedback!r})")
    _check_choice("targets", cfg.targets, TARGET_SCALINGS)
    _check_choice("rendering", cfg.rendering, tuple(RENDERINGS))
    _check_choice("optimizer", cfg.optimizer, OPTIMIZERS)
    _check_rate("momentum", cfg.momentum)
    if cfg.momentum >= 1:
        fail("momentum", f"must be in [0, 1), got {cfg.momentum}")
    if cfg.momentum and cfg.optimizer != "sgd":
        fail("momentum", f"is sgd's; {cfg.optimizer} has its own (got {cfg.momentum})")
    for name in ("adam_beta1", "adam_beta2"):
        _check_rate(name, getattr(cfg, name))
        if getattr(cfg, name) >= 1:
            fail(name, f"must be in [0, 1), got {getattr(cfg, name)}")
    _check_rate("adam_epsilon", cfg.adam_epsilon)
    if cfg.adam_epsilon == 0:
        fail("adam_epsilon", "must be > 0 (it keeps a zero gradient's step finite)")
    _check_rate("rate_scale", cfg.rate_scale)
    if cfg.rate_scale == 0:
        fail("rate_scale", "must be > 0 (it multiplies every stage's rates)")
    _check_choice("scale", cfg.scale, SCALES)
    for i, stage in enumerate(cfg.pretraining):
        _check_stage(f"pretraining[{i}] ({stage.name})", stage, cfg.eval_every)
    if cfg.main is not None:
        _check_stage(f"main ({cfg.main.name})", cfg.main, cfg.eval_every)
    names = [s.name for s in cfg.stages]
    if len(set(names)) != len(names):
        fail("stages", f"stage names must be distinct, got {names}")


# ---------------------------------------------------------------------------------------
# TOML (written beside every run; read back to check a resume asks for the same run)
