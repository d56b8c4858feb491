"""The training protocol of the paper's three studies (paper, "Experimental studies";
SPEC section 6), at the paper's scale or a quick one."""
from __future__ import annotations

import dataclasses

from jcount import JcountError
from jcount.config import SCALES, Config, StageConfig

STUDIES = (1, 2, 3)

# Study 3's schedule: (count_point, count_nopoint, puppet) at s = 0 and s = 1.
STUDY3_SCHEDULE = ((0.4, 0.0, 0.6), (0.81, 0.09, 0.10))

GESTURE_PRETRAINING = StageConfig(
    name="gesture_pretraining", skills=("do_nothing", "pointing"), iterations=2000,
    eta_num=0.0, eta_gest=0.004, train_number=False)
RECITATION_PRETRAINING = StageConfig(
    name="recitation_pretraining", skills=("do_nothing", "pointing", "recitation"),
    iterations=1000, eta_num=0.002, eta_gest=0.001)

_MAIN = dict(name="main", iterations=2000, eta_num=0.001, eta_gest=0.002)
MAIN_STAGES = {
    1: StageConfig(skills=("do_nothing", "pointing", "recitation", "count_point"), **_MAIN),
    2: StageConfig(skills=("do_nothing", "pointing", "recitation", "count_point",
                           "count_nopoint", "puppet"), **_MAIN),
    3: StageConfig(skills=("do_nothing", "pointing", "recitation"), schedule=STUDY3_SCHEDULE,
                   extra_sets_every_point=True, **_MAIN),
}

# The quick scale: the same protocol, shorter (iterations per stage) and a smaller test
# set, so a 4-seed study runs in a few minutes on two CPU cores and still shows learning.
QUICK = dict(gesture_pretraining=800, recitation_pretraining=400, main=800, test_batches=20)


def _scaled(stage: StageConfig, scale: str) -> StageConfig:
    if scale == "paper":
        return stage
    return dataclasses.replace(stage, iterations=QUICK[stage.name])


def check_study(study) -> int:
    try:
        study = int(study)
    except (TypeError, ValueError):
        study = None
    if study not in STUDIES:
        raise JcountError(f"unknown study {study!r}; known: 1, 2, 3")
    return study


def check_scale(scale: str) -> str:
    if scale not in SCALES:
        raise JcountError(f"unknown scale {scale!r}; known: {', '.join(SCALES)}")
    return scale


def pretraining_config(scale: str = "paper", **overrides) -> Config:
    """The two pre-training sessions alone (shared by every study)."""
    scale = check_scale(scale)
    pre = (_scaled(GESTURE_PRETRAINING, scale), _scaled(RECITATION_PRETRAINING, scale))
    fields = {"test_batches": QUICK["test_batches"] if scale == "quick" else 50}
    fields.update(overrides)
    return Config(pretraining=pre, scale=scale, **fields)


def study_config(study, scale: str = "paper", **overrides) -> Config:
    """Pre-training followed by the main training of ``study`` (1, 2 or 3)."""
    study = check_study(study)
    base = pretraining_config(scale, **overrides)
    return dataclasses.replace(base, study=study, main=_scaled(MAIN_STAGES[study], scale))
