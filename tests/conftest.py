"""Fixtures shared by the test modules; the process-wide settings jcount is measured with
(``jcount.configure()``), before any test computes."""
import os

import pytest

import jcount
from jcount.scene import render

jcount.configure()
# Checkpoint after every chunk, as the kills of the resume tests expect (a run's default
# is every 5 minutes: training.CHECKPOINT_EVERY_S); Ray workers started here inherit it.
os.environ["JCOUNT_CHECKPOINT_EVERY_S"] = "0"


def pytest_collection_modifyitems(items):
    """The notebooks (each runs a study or reads the committed ones) are in the slow
    tier."""
    for item in items:
        if item.path.suffix == ".ipynb":
            item.add_marker(pytest.mark.slow)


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
