# %% [markdown]
# # A tiny study from scratch
#
# A Study 2 with a small network and short stages, 2 seeds as one jitted program, in a
# temporary folder (and a temporary cache for the pre-trained networks): pre-training,
# main training, metrics, statistics and the report. The real thing is
# `jcount study 2 --seeds 30 --scale paper`.

# %%
import dataclasses
import json
import os
import tempfile
from pathlib import Path

work = Path(tempfile.mkdtemp())
os.environ["JCOUNT_CACHE"] = str(work / "cache")

import jcount
from jcount import studies
from jcount.findings import report
from jcount.studies import run
from jcount.config import NetworkConfig

jcount.configure()  # the XLA flags and CPU devices jcount is measured with

# (the test suite's tiny Study 2, tests/helpers.py: the programs it compiled already are
# read back from its program cache when the suite runs this notebook)
cfg = studies.study_config(2, "quick", eval_every=2, train_batches=6, test_batches=2,
                           network=NetworkConfig(filters=2, hidden3=12, hidden4=10))
short = lambda stage: dataclasses.replace(stage, iterations=4)
cfg = dataclasses.replace(cfg, pretraining=tuple(map(short, cfg.pretraining)),
                          main=short(cfg.main))
print(cfg.main)

# %%
# (a cell tagged "varies" prints what a JAX run on this CPU decides: the suite compares
# its outputs with the committed ones by kind, not by text, tests/test_notebooks.py)
summary = run.run_study(cfg, seeds=[0, 1], out=work / "tiny", progress=False)
print(json.dumps({k: summary[k] for k in ("count_point", "count_nopoint", "puppet")}))
print("ANOVA:", summary["statistics"]["anova"])

# %%
path = report.write_report(work / "tiny", studies.description)
print(path.read_text()[:1500])
assert (work / "tiny" / "figures" / "children.png").exists()
