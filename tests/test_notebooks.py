"""The notebooks: each is committed executed, from the committed results, so a reader on
GitHub sees its tables and figures; the suite executes it again and checks that it
shows what its committed outputs show. Every notebook also has its plain-text twin, and
the two say the same.

Regenerate the committed outputs (after the results they read change):

    python tests/test_notebooks.py              # every notebook, in place
    python tests/test_notebooks.py study2       # one
"""
import os
import sys
import tempfile
from pathlib import Path

import jupytext
import nbclient
import nbformat
import pytest

NOTEBOOKS = Path(__file__).parent.parent / "notebooks"
PAIRS = sorted(NOTEBOOKS.glob("*.ipynb"))
# a cell whose text is computed by JAX on this CPU (a training's accuracies, a temporary
# folder) is tagged so: its outputs are compared by kind, not by text
VARIES = "varies"


def execute(ipynb: Path):
    """The notebook executed from the notebooks' folder, as a reader of a fresh clone
    runs it: with an empty network cache (``$JCOUNT_CACHE``), so what it shows comes from
    the committed files alone."""
    nb = nbformat.read(ipynb, as_version=4)
    old = os.environ.get("JCOUNT_CACHE")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["JCOUNT_CACHE"] = cache          # the kernel inherits it
        try:
            nbclient.NotebookClient(nb, timeout=1200, kernel_name="python3", resources={
                "metadata": {"path": str(NOTEBOOKS)}}).execute()
        finally:
            if old is None:
                os.environ.pop("JCOUNT_CACHE")
            else:
                os.environ["JCOUNT_CACHE"] = old
    return nb


def shown(nb) -> list[list[tuple]]:
    """What each code cell shows: what it prints and its plain-text, markdown and HTML
    results (their text; only their kind in a cell tagged ``VARIES``), its images by
    kind alone (PNG bytes belong to the plotting library's version), its errors; not
    stderr, where the libraries warn in their machine's words."""
    cells = []
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        varies = VARIES in cell.metadata.get("tags", [])
        items = []
        for out in cell.get("outputs", []):
            if out.output_type == "stream":
                if out.name == "stdout":     # stderr: the libraries' warnings, this machine's
                    items.append(("stdout", None if varies else out.text))
            elif out.output_type in ("execute_result", "display_data"):
                for mime, value in sorted(out.data.items()):
                    text = mime.startswith("text/") and not varies
                    items.append((mime, value if text else None))
            else:
                items.append((out.output_type, out.get("ename"), out.get("evalue")))
        cells.append(items)
    return cells


def test_the_notebooks_are_there():
    names = {p.stem for p in PAIRS}
    assert {"scene_and_skills", "study1", "study2", "study3", "sweeps", "tiny_study",
            "beyond"} <= names


@pytest.mark.parametrize("ipynb", PAIRS, ids=lambda p: p.stem)
def test_notebook_matches_its_text_twin(ipynb):
    text = ipynb.with_suffix(".py")
    assert text.exists(), f"{ipynb.name} has no py:percent twin"
    a, b = jupytext.read(ipynb), jupytext.read(text)
    cells = lambda nb: [(c.cell_type, c.source.strip()) for c in nb.cells]
    assert cells(a) == cells(b), f"{ipynb.name} and {text.name} differ: jupytext --sync"


@pytest.mark.parametrize("ipynb", PAIRS, ids=lambda p: p.stem)
def test_notebook_is_committed_executed(ipynb):
    """Every code cell ran, in order, without an error, and shows something."""
    nb = nbformat.read(ipynb, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    counts = [c.get("execution_count") for c in code]
    assert counts == list(range(1, len(code) + 1)), (
        f"{ipynb.name} is not committed executed in order: python tests/test_notebooks.py "
        f"{ipynb.stem}")
    assert not any(o.output_type == "error" for c in code for o in c.outputs)
    assert sum(len(c.outputs) for c in code) >= len(code) // 2


@pytest.mark.slow
@pytest.mark.parametrize("ipynb", PAIRS, ids=lambda p: p.stem)
def test_notebook_shows_what_it_shows_today(ipynb):
    """Executed again now, the notebook shows what its committed outputs show: a result
    it reads that changed, or code it calls that draws otherwise, shows here."""
    fresh = shown(execute(ipynb))
    committed = shown(nbformat.read(ipynb, as_version=4))
    assert len(fresh) == len(committed)
    for i, (a, b) in enumerate(zip(fresh, committed)):
        assert a == b, (f"{ipynb.name}, code cell {i + 1}, shows otherwise than it was "
                        f"committed: python tests/test_notebooks.py {ipynb.stem}")


if __name__ == "__main__":
    wanted = set(sys.argv[1:])
    for path in PAIRS:
        if not wanted or path.stem in wanted:
            nbformat.write(execute(path), path)
            print(f"executed {path}")
