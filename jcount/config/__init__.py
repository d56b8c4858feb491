"""The frozen, validated run configuration (paper Table 1; decisions.md "The network",
"Learning", "The run").

Shape-deciding values (layer sizes, kernel, pool, the skills of a batch, iteration counts)
are static: they pick the compiled program. Learning rates and the Study 3 schedule are
passed to the program as traced arrays. Everything is validated here, before any compile,
and errors name the field.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field

from jcount.config.checks import validate
from jcount.scene import camera


# Every field declares its role once, on the field (``knob``), and every list the code
# reads is derived from those declarations (``ROLES``, ``BEFORE``, ``INIT_ONLY``,
# ``VALUES``, ``LABELS``, ``TRAINING_FIELDS``; ``Config.pretraining_key``):
# - "static": decides the compiled program (a shape, a branch of its code);
# - "traced": reaches a program as each run's value (``programs.run_values``), so sweep
#   points that differ in it share one program;
# - "init": read by the initialisation alone (no program depends on it);
# - "label": read by no program (what a run is called, its scale).
# ``before``: the field's value before it existed, which every earlier config holds
# implicitly; a config's digests leave a field at that value out (``Config._keyed``),
# so every config reads as it did before the field existed, whatever its default is
# now. ``pretraining=False``: the field cannot touch a pre-trained network, so the
# pre-training cache's key leaves it out (a deny-list: a new field is in the key unless
# it says otherwise). ``calibrated``: one of the calibration's knobs (decisions.md
# "Calibration").
ROLES = ("static", "traced", "init", "label")
_NO_BEFORE = object()


def knob(default=dataclasses.MISSING, *, role: str = "static", before=_NO_BEFORE,
         pretraining: bool = True, calibrated: bool = False, default_factory=None):
    """A config field with its role declared (see above)."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; known: {ROLES}")
    meta = {"role": role, "pretraining": pretraining, "calibrated": calibrated}
    if before is not _NO_BEFORE:
        meta["before"] = before
    if default_factory is not None:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class NetworkConfig:
    """The network of decisions.md "The network"; defaults are the paper's Table 1."""
    filters: int = knob(7)
    kernel: int = knob(3)
    pool: int = knob(2)
    hidden3: int = knob(130)           # static; a sweep pads and masks it where that pays
    hidden4: int = knob(135)
    # traced where a sweep's points differ in them (``programs.NetValues``)
    conv_activation: str = knob("relu", role="traced")
    hidden3_activation: str = knob("tanh", role="traced")
    hidden4_activation: str = knob("sigmoid", role="traced")
    # Every conv filter's bias at initialisation (SPEC 5a: the initialisation is a
    # calibration knob). 0.0 is Keras' zeros (the value before the calibration's fourth
    # phase, config.UNCALIBRATED); a negative value starts the camera noise of the black
    # background below the ReLU, so Hidden 3's 8778 inputs start near zero
    # (../shared/evidence/hidden3-collapse.md). -0.2 was chosen by
    # results/sweeps/calibration4 on the precondition alone. Read only by
    # ``network.init_params``: no compiled program depends on it.
    conv_bias_init: float = knob(-0.2, role="init", before=0.0)
    # A factor on the Glorot draw of Hidden 4's two trigger rows (its input weights from
    # the gesture and number triggers) at initialisation, also an initialisation knob:
    # how strongly Hidden 4 starts apart between trigger on and off may decide whether
    # pointing is learned from the gesture trigger or from the visual line, which the
    # pre-training never shows apart (results/evidence/main-dip.md). 1.0: Glorot's.
    trigger_init_scale: float = knob(1.0, role="init", before=1.0)
    # The two trigger units' value when on (off is 0), an input encoding the paper leaves
    # open ("a vector with two units"; SPEC 5a). Under Adam each weight steps about one
    # rate whatever its input, so an input of value c moves its route's effect into
    # Hidden 4 c times as fast: the gesture trigger's one row can then outgrow the
    # visual line's many routes, which the main training's first batches set against it
    # (results/evidence/stage-starts.md). 10.0: calibration5's choice (the precondition
    # alone); 1.0, the unit vector, is what every run before it used.
    trigger_value: float = knob(10.0, before=1.0)

    def conv_shape(self) -> tuple[int, int]:
        """Spatial size after the valid convolution."""
        return camera.HEIGHT - self.kernel + 1, camera.WIDTH - self.kernel + 1

    def pooled_shape(self) -> tuple[int, int]:
        h, w = self.conv_shape()
        return h // self.pool, w // self.pool

    def flat_size(self) -> int:
        h, w = self.pooled_shape()
        return h * w * self.filters


@dataclass(frozen=True)
class LengthSearch:
    """Study 3's length search (architecture.md "The run"), a stage's ``[search]`` table.

    Every run trains for its own length L (its schedule spans exactly L iterations) and
    is evaluated up to L."""
    # The coarse grid, increasing; the longest is the stage's ``iterations``.
    lengths: tuple[int, ...] = knob(before=())
    # After the coarse grid, the lengths every ``refine`` iterations strictly between the
    # two adjacent coarse lengths whose mean counting accuracy brackets the children's
    # 70 % (next to the closest) are trained too. 0: the coarse grid alone.
    refine: int = knob(0, before=0)
    # How many lengths one program trains (each seed at each: its runs' networks,
    # optimizer states and test images are in memory together); the programs run one
    # after another, the fine phase's too. 0: every length in one program.
    per_program: int = knob(0, before=0)
    # Which lengths are evaluated through their training: "all" (every point of every
    # length, as ``eval_every`` and ``extra_sets_every_point`` ask), or "chosen": each
    # length is evaluated at its end only (every test set), then the chosen length
    # (``analysis.choose_length``, over coarse and fine) is trained again, alone and from
    # the same pre-trained networks, with its full curves; those runs replace its search
    # runs (they train the same, bit for bit). Nothing the paper's analysis reads of a
    # length other than the chosen one is lost but its curves.
    curves: str = knob("all", before="all")
    # How the lengths are chosen for training: "grid", every coarse length, then (with
    # ``refine``) every fine one of the bracket; or "bisect" (``findings.lengths.bisect_search``):
    # the longest, then bisection of the coarse grid for the two adjacent lengths whose
    # means bracket the children's 70 %, then of the fine lengths between them. Bisection
    # trains about log2 of the lengths, and chooses the grid's length wherever the mean
    # accuracy over the grid's lengths (coarse and fine) crosses 70 % once.
    strategy: str = knob("grid", before="grid")


@dataclass(frozen=True)
class StageConfig:
    """One training session: the sub-batches it trains, its length and its rates.

    ``skills`` are the fixed sub-batches (one per skill, each of the batch's 10 layouts).
    A stage with a ``schedule`` adds one more sub-batch per iteration whose counting skill
    (count_point, count_nopoint, puppet) is drawn with probabilities interpolated linearly
    from ``schedule[0]`` at the start to ``schedule[1]`` at the end (Study 3)."""
    name: str = knob(role="label")
    skills: tuple[str, ...] = knob()
    iterations: int = knob(role="traced")
    eta_num: float = knob(role="traced")
    eta_gest: float = knob(role="traced")
    train_number: bool = knob(True)           # False: gesture pre-training's mask
    schedule: tuple[tuple[float, float, float], tuple[float, float, float]] | None = knob(None)
    extra_sets_every_point: bool = knob(False)  # close/far at every point, not only the last
    # Study 3's length search (``LengthSearch``, the stage's ``[search]`` table): one run
    # per length and seed; ``iterations`` is then the longest. None: one run of
    # ``iterations`` per seed.
    search: LengthSearch | None = knob(None)
    # The puppet-incorrect condition in training (decisions.md "Beyond the paper"): each
    # sequence of the puppet's sub-batch is, with this probability, one whose puppet
    # skips a ball or points at one twice (``puppet.training_hands``); its words are
    # still the balls' count. 0: the puppet is always correct.
    puppet_errors: float = knob(0.0, before=0.0)
    # The stage's head-first start (SPEC 5a: warm-up across stages): over its first
    # ``shared_warmup`` iterations the shared layers' step (conv, Hidden 3, Hidden 4) is
    # the optimizer's times (it + 1) / shared_warmup, while the output layers (Number,
    # Gesture) take their full step from the first, so a head that is new to the stage
    # fits the features before its loss moves them (LP-FT, Kumar et al. 2022;
    # results/evidence/stage-starts.md). 0: every layer its full step throughout.
    shared_warmup: int = knob(0, role="traced", before=0)
    # The output layers' warm-up, the same ramp over the stage's first ``head_warmup``
    # iterations (with ``shared_warmup`` equal: the whole network's rate warm-up, which
    # shrinks a fresh Adam's first steps, each of them about the rate on every weight).
    head_warmup: int = knob(0, role="traced", before=0)

    @property
    def n_sub_batches(self) -> int:
        return len(self.skills) + (self.schedule is not None)

    @property
    def run_lengths(self) -> tuple[int, ...]:
        """The training length of each run per seed (one unless a length search)."""
        return self.search.lengths if self.search else (self.iterations,)


@dataclass(frozen=True)
class Config:
    """A whole run: the network, the two pre-trainings and (optionally) the main training."""
    network: NetworkConfig = knob(default_factory=NetworkConfig)
    pretraining: tuple[StageConfig, ...] = knob(())
    main: StageConfig | None = knob(None, pretraining=False)
    study: int = knob(0, role="label", pretraining=False)   # 0: pre-training only
    scale: str = knob("paper", role="label", pretraining=False)
    reduction: str = knob("sum")    # how a batch's per-sequence losses are reduced
    # The unknowns that calibration sets (decisions.md "Calibration"): the own hand in
    # training's images ("closed": the posture nearest the last output, as in evaluation;
    # "teacher": the last step's target), the gesture targets' scaling ("limits" or the
    # postures' "range"), the optimizer ("sgd", with ``momentum``, or "adam"), and one
    # multiplier of every stage's rates (their ratios stay Table 1's). Defaults by the
    # calibration sweep (sweeps/calibration.toml, docs/design.md): the only point whose 8
    # seeds all point well after both pre-trainings.
    feedback: str = knob("teacher", calibrated=True)
    # "mix" (scheduled sampling): each training sequence is fed back closed loop with
    # probability ``closed_share`` (drawn per sequence and iteration; traced), else
    # teacher-forced. Only "mix" reads it; with any other feedback it must be 0.
    closed_share: float = knob(0.0, role="traced", before=0.0, calibrated=True)
    targets: str = knob("limits", calibrated=True)
    # How the scene is drawn (``render.RENDERINGS``): "standard", or an alternative for
    # the robustness of the findings (decisions.md "Beyond the paper").
    rendering: str = knob("standard", before="standard")
    optimizer: str = knob("adam", calibrated=True)
    momentum: float = knob(0.0, calibrated=True)
    # Adam's constants (Keras' defaults): read when a program is traced, so config
    # fields, never module globals an experiment could assign
    adam_beta1: float = knob(0.9, before=0.9)
    adam_beta2: float = knob(0.999, before=0.999)
    adam_epsilon: float = knob(1e-7, before=1e-7)
    rate_scale: float = knob(2.0, role="traced", calibrated=True)
    eval_every: int = knob(50)      # iterations per jitted chunk and between evaluations
    train_batches: int = knob(1000)
    test_batches: int = knob(50)

    def __post_init__(self):
        validate(self)

    @property
    def stages(self) -> tuple[StageConfig, ...]:
        return self.pretraining + ((self.main,) if self.main is not None else ())

    def to_dict(self) -> dict:
        """Every field, but those at their value from before they existed (``BEFORE``)
        where that is still their default: a config file reads as before, and reads
        back the same (a field whose default has moved since is always written)."""
        return _leave_out(self, lambda f, before, default: before == default)

    def _keyed(self) -> dict:
        """The fields the digests see: those not at their value from before they
        existed (``BEFORE``), so every config's digest is what it was before."""
        return _leave_out(self, lambda f, before, default: True, flat=True)

    @property
    def adam(self) -> tuple[float, float, float]:
        """Adam's (beta_1, beta_2, epsilon)."""
        return (self.adam_beta1, self.adam_beta2, self.adam_epsilon)

    def pretraining_key(self) -> str:
        """A digest of everything that decides a seed's pre-trained network."""
        d = self._keyed()
        keep = {k: v for k, v in d.items() if k not in NOT_PRETRAINING}
        keep["version"] = PRETRAINING_VERSION
        return hash_of(keep)

    def digest(self) -> str:
        return hash_of(self._keyed())


def _fields_where(cls, test) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls) if test(f.metadata))


def _befores(cls) -> dict:
    return {f.name: f.metadata["before"] for f in dataclasses.fields(cls)
            if "before" in f.metadata}


# The lists derived from the fields' declarations (``knob``).
# The fields that the pre-training cache's key leaves out.
NOT_PRETRAINING = _fields_where(Config, lambda m: not m["pretraining"])
# Each part's fields read by no program.
LABELS = _fields_where(Config, lambda m: m["role"] == "label")
# Each part's fields that reach a program as each run's values (``programs.run_values``).
VALUES = {"config": _fields_where(Config, lambda m: m["role"] == "traced"),
          "stage": _fields_where(StageConfig, lambda m: m["role"] == "traced"),
          "network": _fields_where(NetworkConfig, lambda m: m["role"] == "traced")}
# The Config fields of how a network is trained (the calibration's knobs), and their
# values before the calibration (with the conv biases' start before its fourth phase):
# what the evidence experiments (experiments/) measured against, and what
# jcount/studies/uncalibrated*.toml keep reachable.
TRAINING_FIELDS = _fields_where(Config, lambda m: m["calibrated"])
UNCALIBRATED = {"feedback": "closed", "closed_share": 0.0, "targets": "limits",
                "optimizer": "sgd", "momentum": 0.0, "rate_scale": 1.0,
                "network": NetworkConfig(conv_bias_init=0.0, trigger_value=1.0)}

def with_stage_fields(cfg: Config, stages: dict) -> Config:
    """``cfg`` with fields of its stages set by name ({stage name: {field: value}})."""
    pre = tuple(dataclasses.replace(s, **stages.get(s.name, {})) for s in cfg.pretraining)
    main = (dataclasses.replace(cfg.main, **stages.get(cfg.main.name, {}))
            if cfg.main is not None else None)
    return dataclasses.replace(cfg, pretraining=pre, main=main)


# The stage starts' knobs as every run before calibration phase 5 had them (the
# trigger units' on-value, the recitation pre-training's head-first start): what the
# evidence experiments before it measured against, and the uncalibrated studies keep.
BEFORE_PHASE5 = {"network": {"trigger_value": 1.0},
                 "stages": {"recitation_pretraining": {"shared_warmup": 0}}}


def before_phase5(cfg: Config) -> Config:
    """``cfg`` with the stage starts' knobs from before calibration phase 5."""
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(
        cfg.network, **BEFORE_PHASE5["network"]))
    return with_stage_fields(cfg, BEFORE_PHASE5["stages"])


# Bump when a change to the code changes what a pre-trained network is (4: the per-step
# accuracies join the metrics).
PRETRAINING_VERSION = 4


def _defaults(cls) -> dict:
    return {f.name: (f.default if f.default is not dataclasses.MISSING
                     else f.default_factory()) for f in dataclasses.fields(cls)
            if f.default is not dataclasses.MISSING
            or f.default_factory is not dataclasses.MISSING}


# A length search's fields as the digests name them: they were the stage's own before
# they moved into its ``search`` table, and the digests still see them there.
SEARCH_FIELDS = {"lengths": "lengths", "refine": "refine",
                 "per_program": "lengths_per_program", "curves": "search_curves",
                 "strategy": "search_strategy"}
# Each part's fields at their value from before they existed (a length search's as
# the stage's own, named as the digests name them).
BEFORE = {"config": _befores(Config), "network": _befores(NetworkConfig),
          "stage": {**{SEARCH_FIELDS[f]: v for f, v in _befores(LengthSearch).items()},
                    **_befores(StageConfig)}}
# The network fields read by the initialisation alone, each at its value from before it
# existed: no compiled program depends on them (``network.computed`` sets them so; a
# sweep's points differing in them share one program).
INIT_ONLY = {f: BEFORE["network"][f]
             for f in _fields_where(NetworkConfig, lambda m: m["role"] == "init")}


def _leave_out(cfg: "Config", when, flat: bool = False) -> dict:
    """``cfg`` as a dict without each field at its ``BEFORE`` value for which
    ``when(field, before, default)`` holds (a stage's ``search`` None left out).
    ``flat``: a stage's ``search`` fields as its own, named as ``SEARCH_FIELDS`` says."""
    d = dataclasses.asdict(cfg)
    stages = list(d["pretraining"]) + ([d["main"]] if d["main"] else [])
    for s in stages:
        search = s.pop("search")
        if flat:
            before = BEFORE["stage"]
            s.update({old: before[old] for old in SEARCH_FIELDS.values()})
            s.update({SEARCH_FIELDS[f]: v for f, v in (search or {}).items()})
        elif search is not None:
            s["search"] = search
    parts = [("config", d, _defaults(Config)), ("network", d["network"], _defaults(NetworkConfig))]
    parts += [("stage", s, _defaults(StageConfig)) for s in stages]
    for part, fields, defaults in parts:
        for f, before in BEFORE[part].items():
            if f in fields and fields[f] == before and when(f, before, defaults.get(f)):
                del fields[f]
    return d


def hash_of(obj) -> str:
    text = json.dumps(obj, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# A config's files (``config.toml``): written and read in ``config.files``.
from jcount.config.files import from_dict, load_toml, to_toml  # noqa: E402
