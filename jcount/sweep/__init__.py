"""Hyperparameter grid search (paper, "Network architecture": the search in two phases;
architecture.md "Sweeps"): ``jcount sweep FILE --out DIR [--resume]``.

A sweep file (``sweeps/*.toml``) is a base study config plus axes over any of its fields;
the grid is every combination of the axes' values, each point run for the file's seeds.
Points are grouped into as few programs as their shapes allow:

- values that are traced (every learning rate, the activations, and training lengths,
  which the runs of a program follow by freezing past their own length) never split a
  group;
- Hidden 3 and Hidden 4 widths are padded to the group's largest and masked
  (``padding.pad_params``), when the estimated compute of the padding costs less than the
  compile it saves (``pad = "auto"``; ``true`` / ``false`` force it);
- anything else that decides a shape (filters, kernel, pool, the skills, the batch
  counts) gets one compile per distinct value.

Every (point, seed) is one run on the program's run axis; a run is exactly the study
config of its point run alone (tested). Each group's results are written when it ends and
its progress is checkpointed, so a killed sweep resumes. The output: ``points.csv`` and
``points.json`` (each point's values, mean score, 95 % CI and per-seed scores),
``best.toml`` (the best point as a config ``jcount study`` runs), ``summary.json`` and
``figures/``.

The package, one job a module: ``spec`` reads a sweep file into its points' configs,
``groups`` decides which points share a program (with ``engine.cost``'s model),
``memory`` refuses what would not fit, ``runner`` trains the groups and writes the
outputs, ``results`` turns scores into tables, ``figures`` draws them.
"""
from jcount.sweep.groups import Group, make_groups
from jcount.sweep.results import (best_point, importance, load_results, marginal,
                                  point_scores, point_table, table_markdown)
from jcount.sweep.runner import run_sweep, shares_pretraining, sweep_programs
from jcount.sweep.spec import SCORES, Score, Sweep, load_sweep

__all__ = ["Group", "SCORES", "Score", "Sweep", "best_point", "importance",
           "load_results", "load_sweep", "make_groups", "marginal", "point_scores",
           "point_table", "run_sweep", "shares_pretraining", "sweep_programs",
           "table_markdown"]
