# %% [markdown]
# # Study 3, from its committed results
#
# Study 3: skills 1-3 plus one counting sub-batch per iteration drawn from a schedule over training progress, at several training lengths L in one program; the analysis uses the L whose mean accuracy over skills 4-6 is closest to the children's 70 % (paper Figs. 8, 11-14).
#
# This notebook reads only `results/study3/` (written by
# `jcount study 3 --seeds 30 --scale paper`), recomputes the statistics (the report
# below is made afresh from the metrics) and redraws the figures.

# %%
import tempfile
from pathlib import Path

from IPython.display import Image, Markdown, display

from jcount import analysis, report

RUN = next((p for p in (Path("../results/study3"), Path("results/study3"))
            if (p / "metrics.npz").exists()), None)
have = RUN is not None
print(RUN if have else "results/study3 holds no run yet: run the command above")
if have:
    run = analysis.load_run(RUN)
    st = analysis.study_statistics(run)
    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    display(Markdown(report.report_text(run, st, figs=[])))

# %% [markdown]
# ## The length search

# %%
if have:
    for length, value in st["mean_counting_by_length"].items():
        print(f"L = {length}: mean accuracy of skills 4-6 {value:.3f}")
    print("chosen:", L, "(closest to the children's 70 %)")

# %% [markdown]
# ## The figures, redrawn

# %%
if have:
    with tempfile.TemporaryDirectory() as tmp:
        for name in report.figures(run, st, Path(tmp)):
            display(Image(filename=str(Path(tmp) / name)))
