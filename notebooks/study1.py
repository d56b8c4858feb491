# %% [markdown]
# # Study 1, from its committed results
#
# Study 1: the main training adds counting with pointing (skills 1-4); the model is tested on counting with pointing, without pointing and with a pointing puppet (paper Fig. 9).
#
# This notebook reads only `results/study1/` (written by
# `jcount study 1 --seeds 30 --scale paper`), recomputes the statistics (the report
# below is made afresh from the metrics) and redraws the figures.

# %%
from IPython.display import Markdown, display

import jcount
from jcount.findings import report

jcount.configure()  # the XLA flags and CPU devices jcount is measured with

found = report.committed_run("study1")
have = found is not None
if have:
    run, st = found
    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    display(Markdown(report.report_text(run, st, figs=[])))

# %% [markdown]
# ## Per seed
# Each seed's final accuracy with pointing against without: the seeds are not one cloud.

# %%
if have:
    import matplotlib.pyplot as plt
    fin = at["final"]
    plt.scatter(fin["count_point"]["by_seed"], fin["count_nopoint"]["by_seed"])
    plt.xlabel("counting with pointing"); plt.ylabel("counting without pointing")
    plt.title(f"Study 1, each of {st['seeds']} seeds at L = {L}")

# %% [markdown]
# ## The figures, redrawn

# %%
if have:
    report.show_figures(run, st)

# %% [markdown]
# ## Watch it count
# One right and one wrong count per condition, seed 0 (`jcount show`), from the run's
# kept final network (`results/study1/networks/seed-0.npz`), so a fresh clone shows them
# too.

# %%
if have:
    from jcount.beyond import show
    show.show_counts(run.path, seed=0)
