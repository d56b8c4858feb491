"""Every notebook has its plain-text twin, and the two say the same (the test run
executes the .ipynb files themselves: nbmake, see pyproject.toml)."""
from pathlib import Path

import jupytext
import pytest

NOTEBOOKS = Path(__file__).parent.parent / "notebooks"
PAIRS = sorted(NOTEBOOKS.glob("*.ipynb"))


def test_the_notebooks_are_there():
    names = {p.stem for p in PAIRS}
    assert {"scene_and_skills", "study1", "study2", "study3", "sweeps", "tiny_study"} <= names


@pytest.mark.parametrize("ipynb", PAIRS, ids=lambda p: p.stem)
def test_notebook_matches_its_text_twin(ipynb):
    text = ipynb.with_suffix(".py")
    assert text.exists(), f"{ipynb.name} has no py:percent twin"
    a, b = jupytext.read(ipynb), jupytext.read(text)
    cells = lambda nb: [(c.cell_type, c.source.strip()) for c in nb.cells]
    assert cells(a) == cells(b), f"{ipynb.name} and {text.name} differ: jupytext --sync"
