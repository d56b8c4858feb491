# %% [markdown]
# # Beyond the paper, from its committed results
#
# The analyses the paper did not run, on the final networks of Study 2 and of Study 3 at
# its chosen length (docs/decisions.md, "Beyond the paper"): the children's puppet-incorrect
# condition, the anatomy of counting errors, and Hidden 4 over a count.
#
# This notebook reads only `results/beyond/` (written by
# `jcount beyond results/study2 --out results/beyond/study2`, and the same for
# `results/study3_chosen`), and redraws the figures from the per-seed arrays.

# %%
import io
from pathlib import Path

from IPython.display import Image, Markdown, display

import jcount
from jcount.beyond import beyond_figures, beyond_report
from jcount.findings.plotting import pyplot

jcount.configure()  # the XLA flags and CPU devices jcount is measured with


def show(fig):
    """The figure as a PNG in the notebook (jcount draws on matplotlib's Agg backend)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    display(Image(buf.getvalue()))
    plt.close(fig)


found = {}
for name in ("study2", "study3_chosen"):
    for base in (Path("../results/beyond"), Path("results/beyond")):
        if (base / name / "beyond.npz").exists():
            found[name] = beyond_report.load_beyond(base / name)
            break
    else:
        print(f"results/beyond/{name} holds no analysis yet")

# %% [markdown]
# ## The puppet-incorrect condition
# Does the count follow the puppet: one short after a skipped ball, one long after a
# double point?

# %%
plt = pyplot()
for name, (r, st) in found.items():
    fig, ax = plt.subplots(figsize=(6.5, 4))
    beyond_figures.puppet_figure(r, ax)
    ax.set_title(f"{name}: counting with a puppet that errs")
    show(fig)
    shift = st["statistics"]["puppet"]
    display(Markdown("\n".join(
        f"- {e}: final answer n {100 * shift[e]['final']['mean']:.1f} %, on the puppet's "
        f"points {100 * shift[e]['follows']['mean']:.1f} %" for e in shift)))

# %% [markdown]
# ## The anatomy of counting errors
# What the words did, and in counting with pointing, what the hand did at the same steps.

# %%
for name, (r, st) in found.items():
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    beyond_figures.anatomy_figure(r, axes)
    fig.suptitle(name)
    show(fig)

# %% [markdown]
# ## Hidden 4 over a count
# Each skill's mean state at each word on the first two principal components (one seed),
# and the order of the words along the first component (every seed).

# %%
for name, (r, st) in found.items():
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    beyond_figures.hidden4_figure(r, axes)
    fig.suptitle(name)
    show(fig)
    h4 = st["statistics"]["hidden4"]
    display(Markdown("\n".join(f"- {s}: rho {d['mean']:.3f} ± {d['ci']:.3f}"
                               for s, d in h4["rho"].items())))

# %% [markdown]
# ## Robustness: which findings hold with other seeds and another rendering
# `jcount robustness` sets the runs of one study side by side (results/robustness/).

# %%
import json

for name in ("study2", "study3"):
    for base in (Path("../results/robustness"), Path("results/robustness")):
        if (base / name / "robustness.json").exists():
            cmp = json.loads((base / name / "robustness.json").read_text())
            runs = ", ".join(f"{m['run']} ({m['what']})" for m in cmp["runs"])
            rows = [f"| {q} | " + " | ".join("yes" if ok else "no" for ok in oks) + " |"
                    for part in ("paper", "beyond") for q, oks, _ in (cmp[part] or [])]
            head = "| finding | " + " | ".join(f"run {i + 1}" for i in
                                                range(len(cmp["runs"]))) + " |"
            display(Markdown(f"**Study {cmp['study']}**: {runs}\n\n{head}\n|"
                             + "---|" * (len(cmp["runs"]) + 1) + "\n" + "\n".join(rows)))
            break
    else:
        print(f"results/robustness/{name} holds no comparison yet")

# %% [markdown]
# ## Trained with an erring puppet, beside the same seeds trained with a correct one
# `jcount beyond RUN --beside BASE`: the same seeds and pre-trained networks, paired.

# %%
for base in (Path("../results/beyond"), Path("results/beyond")):
    where = base / "study2_puppet_incorrect-seeds30"
    if (where / "beyond.json").exists():
        beside = json.loads((where / "beyond.json").read_text())["statistics"]["beside"]
        display(Markdown("\n".join(
            [f"Beside `{beside['base']}` (differs in: {'; '.join(beside['differs'])})", "",
             "| measure | erring puppet in training | correct puppet | paired p |",
             "|---|---|---|---|"]
            + [f"| {k} | {100 * a['mean']:.1f} % | {100 * b['mean']:.1f} % | "
               + (f"{p['p']:.3g}" if p["p"] is not None else "n/a") + " |"
               if "rho" not in k else
               f"| {k} | {a['mean']:.3f} | {b['mean']:.3f} | "
               + (f"{p['p']:.3g}" if p["p"] is not None else "n/a") + " |"
               for k, a, b, p in beside["rows"]])))
        break
else:
    print("results/beyond/study2_puppet_incorrect-seeds30 holds no analysis yet")
