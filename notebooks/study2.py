# %% [markdown]
# # Study 2, from its committed results
#
# Study 2: all six skills in every batch of the main training (paper Fig. 10).
#
# This notebook reads only `results/study2/` (written by
# `jcount study 2 --seeds 30 --scale paper`), recomputes the statistics (the report
# below is made afresh from the metrics) and redraws the figures.

# %%
import tempfile
from pathlib import Path

from IPython.display import Image, Markdown, display

from jcount import analysis, report

RUN = next((p for p in (Path("../results/study2"), Path("results/study2"))
            if (p / "metrics.npz").exists()), None)
have = RUN is not None
print(RUN if have else "results/study2 holds no run yet: run the command above")
if have:
    run = analysis.load_run(RUN)
    st = analysis.study_statistics(run)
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
    with tempfile.TemporaryDirectory() as tmp:
        for name in report.figures(run, st, Path(tmp)):
            display(Image(filename=str(Path(tmp) / name)))
