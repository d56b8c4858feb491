"""Evaluation on a test set (paper, "Training description"; architecture.md "The run").

Every test batch holds the 10 layouts (numerosities 1..10) under all 6 skills. Per skill
and numerosity, three accuracies over the test set's batches:
- number: the argmax number word matches the target at all 15 steps;
- final answer: the argmax at the last step matches the last target (n when counting);
- gesture: the posture nearest the gesture output matches the target at all 15 steps;
- number_step, gesture_step: the fraction of the 15 steps whose word (posture) is right,
  what a Keras ``accuracy`` metric reports.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jcount.config import NetworkConfig
from jcount.engine import learning
from jcount.model import encoders
from jcount.scene.skills import SKILLS, nearest_posture
from jcount.runfolder.metrics import METRICS
from jcount.scene import render
from jcount.scene.layouts import Layouts

ALL_SKILLS = np.arange(len(SKILLS), dtype=np.int32)   # numpy: importing starts no backend


def batch_correct(params, net: NetworkConfig, scene: render.Scene, layouts: Layouts,
                  balls: jax.Array | None = None, encoder: str = "local"):
    """[6 skills, L layouts, 5 metrics] (1/0, or per step the fraction right) for the
    layouts [L, 11] under every skill
    (no gradients); ``balls``: their ball images, if rendered already. ``encoder``: "local"
    keeps only each step's decisions (``encoders.decisions``); "plain" or "variants" run
    that encoder's unroll and read them from its outputs."""
    batch = learning.Batch(layouts, ALL_SKILLS)
    seqs = learning.sequences(batch)
    tg = seqs.targets
    if balls is None:
        balls = learning.ball_images(scene, layouts)
    if encoder == "local":
        said, pointed = encoders.decisions(params, net, scene, balls, seqs)
    else:
        out = encoders.unroll(params, net, scene, balls, seqs, encoder=encoder)
        said = jnp.argmax(out.logits, axis=-1)                            # [B, 15]
        pointed = nearest_posture(out.gesture, scene.gestures)            # [B, 15]
    words, points = said == tg.number, pointed == tg.gesture            # [B, 15]
    ok = jnp.stack([jnp.all(words, axis=1), said[:, -1] == tg.number[:, -1],
                    jnp.all(points, axis=1), words.mean(axis=1, dtype=jnp.float32),
                    points.mean(axis=1, dtype=jnp.float32)], axis=-1)     # [B, 5]
    return ok.astype(jnp.float32).reshape(len(SKILLS), layouts.columns.shape[0],
                                          len(METRICS))


# Test batches evaluated together: one pass over up to this many batches' layouts (each
# frame table and matmul is then large, and the scan runs once per group, not per batch).
EVAL_GROUP = 25


def _group(n: int) -> int:
    return max(g for g in range(1, min(n, EVAL_GROUP) + 1) if n % g == 0)


def render_test(scene: render.Scene, test: Layouts) -> jax.Array:
    """The ball images [n, 10, H, W] of a test set [n, 10, 11]: a test set is evaluated
    some 40 times per stage, and its images (noise included) are the same each time."""
    n, per = test.columns.shape[:2]
    flat = jax.tree.map(lambda a: a.reshape(n * per, *a.shape[2:]), test)
    images = learning.ball_images(scene, flat)
    return images.reshape(n, per, *images.shape[1:])


def evaluate(params, net: NetworkConfig, scene: render.Scene, test: Layouts,
             images: jax.Array | None = None, encoder: str = "local") -> jax.Array:
    """Accuracies [6 skills, 10 numerosities, 5 metrics] over a test set [n, 10, 11];
    ``images``: its ``render_test`` (else rendered here); ``encoder``: the run's
    (``batch_correct``)."""
    n, per = test.columns.shape[:2]
    if images is None:
        images = render_test(scene, test)
    g = _group(n)
    groups = jax.tree.map(lambda a: a.reshape(n // g, g * per, *a.shape[2:]),
                          (test, images))
    correct = jax.lax.map(lambda xs: batch_correct(params, net, scene, *xs, encoder=encoder),
                           groups)
    correct = correct.reshape(n // g, len(SKILLS), g, per, len(METRICS))
    return jnp.mean(correct.astype(jnp.float32), axis=(0, 2))
