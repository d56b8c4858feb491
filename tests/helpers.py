"""What the test modules share besides fixtures (those are in conftest.py): the tiny
network and its batches, a tiny study, a file written for a test. No test module imports
another; each imports from here."""
import dataclasses

import jax
import jax.numpy as jnp

from jcount import studies
from jcount.config import LengthSearch, NetworkConfig
from jcount.engine import learning
from jcount.scene import layouts

# the network tests' tiny network
SMALL = NetworkConfig(filters=2, hidden3=12, hidden4=10)


def batch(key=1, skills=(0, 1, 2, 3, 4, 5), n_layouts=10):
    """A training batch of the 10 layouts drawn from ``key`` (the first ``n_layouts`` of
    them), one sub-batch per skill."""
    data = layouts.dataset(jax.random.key(key), 1)
    return learning.Batch(layouts.Layouts(data.columns[0, :n_layouts], data.keys[0, :n_layouts]),
                          jnp.asarray(skills, jnp.int32))


def lively(params, recurrent=10.0, gesture=30.0):
    """Make the gesture output vary from step to step (the closed loop then draws many
    different hands), as a partly trained network's does."""
    p = dict(params)
    p["hidden4"] = dict(params["hidden4"], w=params["hidden4"]["w"] * recurrent,
                        u=params["hidden4"]["u"] * recurrent)
    p["gesture"] = dict(params["gesture"], w=params["gesture"]["w"] * gesture)
    return p


def tiny(study=3, lengths=(2, 4), main=4, **net):
    """Study ``study``'s protocol with a tiny network and 4-iteration stages; Study 3 as a
    length search over ``lengths`` (the longest: ``main``). notebooks/tiny_study.py
    writes ``tiny(study=2)`` out (a notebook does not import the tests), so that it
    shares its programs: keep the two alike."""
    cfg = studies.study_config(study, "quick", eval_every=2, train_batches=6, test_batches=2,
                               network=NetworkConfig(filters=2, hidden3=12, hidden4=10, **net))
    shorten = lambda s: dataclasses.replace(s, iterations=4)
    stage = dataclasses.replace(cfg.main, iterations=main, search=None)
    if stage.schedule is not None and lengths:
        stage = dataclasses.replace(stage, search=LengthSearch(tuple(lengths)))
    return dataclasses.replace(cfg, pretraining=tuple(map(shorten, cfg.pretraining)),
                               main=stage)


def searching(cfg, main=None, **fields):
    """``cfg`` with ``main``'s (default: its own) length search's ``fields`` replaced
    (a search of no lengths where it has none)."""
    main = main or cfg.main
    search = dataclasses.replace(main.search or LengthSearch(()), **fields)
    return dataclasses.replace(cfg, main=dataclasses.replace(main, search=search))


_ONCE = {}


def once(key, compute):
    """``compute()`` the first time ``key`` is asked for in this session, then its
    value: a slow path's results that several comparisons read (one compile)."""
    if key not in _ONCE:
        _ONCE[key] = compute()
    return _ONCE[key]


def write(tmp_path, text, name="grid.toml"):
    """``text`` as the file ``name`` in ``tmp_path``; its path."""
    path = tmp_path / name
    path.write_text(text)
    return path
