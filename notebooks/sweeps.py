# %% [markdown]
# # The hyperparameter sweeps, from their committed results
#
# The paper tuned its network in two phases (section "Network architecture"): first the
# parts responsible for pointing, under gesture pre-training; then the rest, with the
# full network. This notebook reads `results/sweeps/` (written by `jcount sweep`; the
# command for each is in its section) and shows each sweep's table, best point and
# figures, against Table 1's values.

# %%
from pathlib import Path

from IPython.display import Image, Markdown, display

import jcount
from jcount import sweep

jcount.configure()  # the XLA flags and CPU devices jcount is measured with

ROOT = Path("..") if Path("../results").exists() else Path(".")
TABLE1 = {"network.filters": 7, "network.kernel": 3, "network.hidden3": 130,
          "network.hidden4": 135, "gesture_pretraining.eta_gest": 0.004,
          "recitation_pretraining.eta_num": 0.002, "recitation_pretraining.eta_gest": 0.001,
          "main.eta_num": 0.001, "main.eta_gest": 0.002}


def show(name):
    out = ROOT / "results" / "sweeps" / name
    if not (out / "summary.json").exists():
        display(Markdown(f"*`{out}` holds no finished sweep: run "
                         f"`jcount sweep sweeps/{name}.toml --out {out}`*"))
        return
    summary, table = sweep.load_results(out)
    s = sweep.load_sweep(ROOT / "sweeps" / f"{name}.toml")
    score = sweep.SCORES[summary["score"]]
    best = summary["best"]
    table1 = [r for r in table if all(r[a] == TABLE1.get(a, r[a]) for a in s.axes)]
    values = ", ".join(f"{a} = {best[a]}" for a in s.axes)
    lines = [(f"**{summary['description']}**: {summary['points']} points x "
              f"{len(summary['seeds'])} seeds in {summary['groups']} program group(s), "
              f"{summary['wall_s']:.0f} s."),
             f"Best: point {best['point']} ({values}), {score.label} {best['mean']:.3f}."]
    if table1:
        r = table1[0]
        rank = sorted(table, key=lambda x: -x["mean"] if score.higher_is_better
                      else x["mean"]).index(r) + 1
        lines.append(f"Table 1's point: {score.label} {r['mean']:.3f}, rank {rank} of "
                     f"{len(table)}.")
    display(Markdown("\n\n".join(lines)))
    display(Markdown(sweep.table_markdown(table, list(s.axes), top=10,
                                          higher_is_better=score.higher_is_better)))
    for fig in summary["figures"]:
        display(Image(filename=str(out / "figures" / fig), width=420))


# %% [markdown]
# ## Phase 1: pointing, under gesture pre-training
# `jcount sweep sweeps/phase1_pointing.toml --out results/sweeps/phase1_pointing`

# %%
show("phase1_pointing")

# %% [markdown]
# ## Phase 2: the main training's rates, with the full pipeline (Study 2)
# `jcount sweep sweeps/phase2_full.toml --out results/sweeps/phase2_full`

# %%
show("phase2_full")

# %% [markdown]
# ## The quick grid (a few minutes; the throughput figure)
# `jcount sweep sweeps/quick.toml --out results/sweeps/quick`

# %%
show("quick")

# %% [markdown]
# ## The calibration of the pre-training (decisions.md "Calibration"): the precondition
# `jcount sweep sweeps/calibration.toml --out results/sweeps/calibration`: both
# pre-trainings, 8 seeds, scored by the lowest of pointing after each pre-training and
# recitation and do-nothing after the second. Every point's parts of that score:

# %%
show("calibration")
out = ROOT / "results" / "sweeps" / "calibration"
if (out / "points.json").exists():
    _, table = sweep.load_results(out)
    parts = ["pointing_first", "pointing", "recitation", "do_nothing", "pointing_step"]
    head = "| feedback | targets | optimizer | rate x | " + " | ".join(parts) + " |"
    rows = [head, "|" + "---|" * (4 + len(parts))]
    for r in sorted(table, key=lambda r: -r["mean"]):
        rows.append(f"| {r['feedback']} | {r['targets']} | {r['optimizer']} | "
                    f"{r['rate_scale']} | " + " | ".join(
                        f"{r['scores'][p]:.3f}" for p in parts) + " |")
    display(Markdown("\n".join(rows)))
