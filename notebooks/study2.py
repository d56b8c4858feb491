# %% [markdown]
# # Study 2, from its committed results
#
# Study 2: all six skills in every batch of the main training (paper Fig. 10).
#
# This notebook reads only `results/study2/` (written by
# `jcount study 2 --seeds 30 --scale paper`), recomputes the statistics (the report
# below is made afresh from the metrics) and redraws the figures.

# %%
from IPython.display import Markdown, display

import jcount
from jcount.findings import report

jcount.configure()  # the XLA flags and CPU devices jcount is measured with

found = report.committed_run("study2")
have = found is not None
if have:
    run, st = found
    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    display(Markdown(report.report_text(run, st, figs=[])))

# %% [markdown]
# ## Per seed
# Recitation against counting: which seeds count, which only recite?

# %%
if have:
    import matplotlib.pyplot as plt
    fin = at["final"]
    plt.scatter(fin["recitation"]["by_seed"], fin["puppet"]["by_seed"])
    plt.xlabel("recitation"); plt.ylabel("counting with a pointing puppet")
    plt.title(f"Study 2, each of {st['seeds']} seeds")

# %% [markdown]
# ## The figures, redrawn

# %%
if have:
    report.show_figures(run, st)

# %% [markdown]
# ## Watch it count
# One right and one wrong count per condition, seed 0 (`jcount show`; the frames need
# the run's final networks, which its run keeps in the cache: a fresh clone has none,
# and the cell says what to run).

# %%
if have:
    from jcount.beyond import show
    show.show_counts(run.path, seed=0)
