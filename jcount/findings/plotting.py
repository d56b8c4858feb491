"""Matplotlib, imported when a figure is first drawn (it is slow to import) and on the
file-only Agg backend, so figures are written the same with or without a display."""
from __future__ import annotations


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt
