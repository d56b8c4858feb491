# %% [markdown]
# # Study 3, from its committed results
#
# Study 3: skills 1-3 plus one counting sub-batch per iteration drawn from a schedule over training progress, at several training lengths L; the analysis uses the L whose mean accuracy over skills 4-6 is closest to the children's 70 % (paper Figs. 8, 11-14).
#
# This notebook reads only `results/study3/` (written by
# `jcount study 3 --seeds 30 --scale paper`), recomputes the statistics and redraws the
# figures. `jcount report results/study3` writes the same into `report.md`.

# %%
from pathlib import Path

from IPython.display import Image, Markdown, display

from jcount import analysis, report

RUN = Path("../results/study3")
if not (RUN / "metrics.npz").exists():
    RUN = Path("results/study3")            # run from the repository root
have = (RUN / "metrics.npz").exists()
print(RUN, "has a run" if have else "holds no run yet: run the command above")

# %% [markdown]
# ## The statistics, recomputed

# %%
if have:
    run = analysis.load_run(RUN)
    st = analysis.study_statistics(run)
    L = st["chosen_length"]
    at = st["by_length"][str(L)]
    print(f"{st['seeds']} seeds; lengths {st['lengths']}; analysed at L = {L}")
    print("ANOVA over skills 4-6:", at["anova"])
    print("Tukey HSD p:", {k: round(v, 4) for k, v in at["tukey"].items()})
    for finding, holds, numbers in report.findings(run.config.study, at):
        print(f"- {finding}: {'holds' if holds else 'does NOT hold'} ({numbers})")

# %% [markdown]
# ## The figures, redrawn

# %%
if have:
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        for name in report.figures(run, st, Path(tmp)):
            display(Markdown(f"**{name}**"))
            display(Image(filename=str(Path(tmp) / name)))
