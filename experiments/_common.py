"""What the evidence experiments share. Each experiment is a script whose result backs a
design choice (docs/design.md), run from the repository's root as ``python
experiments/NAME.py``; it writes ``results/evidence/NAME.json``."""
from __future__ import annotations

import json
from pathlib import Path

from jcount.io import atomic_path


def write_result(path: str | Path, result: dict) -> None:
    """Write an experiment's result as JSON, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(result, indent=2) + "\n")
