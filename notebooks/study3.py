# %% [markdown]
# # Study 3, from its committed results
#
# Study 3: skills 1-3 plus one counting sub-batch per iteration drawn from a schedule over
# training progress, at several training lengths L: a coarse grid in one program, then a
# finer one where the mean accuracy over skills 4-6 crosses the children's 70 %; the
# analysis uses the L closest to 70 % (paper Figs. 8, 11-14).
#
# This notebook reads only `results/study3/` (written by
# `jcount study 3 --seeds 30 --scale paper`), recomputes the statistics (the report
# below is made afresh from the metrics) and redraws the figures.

# %%
from IPython.display import Markdown, display

import jcount
from jcount.findings import report

jcount.configure()  # the XLA flags and CPU devices jcount is measured with

found = report.committed_run("study3")
have = found is not None
if have:
    run, st = found
    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    display(Markdown(report.report_text(run, st, figs=[])))

# %% [markdown]
# ## The length search

# %%
if have:
    search = st["search"]
    for length, value in st["mean_counting_by_length"].items():
        phase = "coarse" if int(length) in search["coarse"] else "fine"
        print(f"L = {length} ({phase}): mean accuracy of skills 4-6 {value:.3f}")
    print("chosen:", L, "(closest to the children's 70 %)")

# %% [markdown]
# ## The figures, redrawn

# %%
if have:
    report.show_figures(run, st)

# %% [markdown]
# ## Watch it count
# One right and one wrong count per condition, seed 0, of Study 3 at its chosen length
# (`results/study3_chosen`: a length search keeps no networks, so its L is run on its
# own; `jcount show`). The frames need that run's final networks in the cache: a fresh
# clone has none, and the cell says what to run (tagged "varies": its words name this
# machine's cache folder).

# %%
from pathlib import Path

from jcount.beyond import show

chosen = next((p for p in (Path("../results/study3_chosen"), Path("results/study3_chosen"))
               if (p / "metrics.npz").exists()), None)
if chosen is not None:
    show.show_counts(chosen, seed=0)
