# %% [markdown]
# # The scene and the six skills
#
# jcount renders the robot's camera: white table-tennis balls on a black table (5 rows x
# 11 columns), the trigger line at the right edge, and the iCub's hand pointing at a
# column of the lowest row (decisions.md "The scene", "Skills", paper Fig. 2c-e). This
# notebook draws a few frames and the targets each skill asks for on one layout.

# %%
import jax
import matplotlib.pyplot as plt
import numpy as np

import jcount
from jcount.scene import skills
from jcount.scene import layouts, postures, render
from jcount.scene.sheet import sheet_images

jcount.configure()  # the XLA flags and CPU devices jcount is measured with

scene = render.make_scene()
frames = sheet_images(seed=0)
fig, axes = plt.subplots(3, 2, figsize=(11, 5))
for ax, (title, img) in zip(axes.flat, frames[:6]):
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.axis("off")
fig.tight_layout()

# %% [markdown]
# ## The 12 postures
# Eleven pointing postures (inverse kinematics of the iCub right arm, one per column) and
# the base posture, as joint angles; the network's gesture output is these scaled to
# [0, 1] by the joint limits.

# %%
table = postures.posture_table()
print(np.round(table, 1))
targets = np.asarray(postures.gesture_targets())
gaps = np.linalg.norm(np.diff(targets[:11], axis=0), axis=1)
print("distance between neighbouring columns' postures (scaled):", np.round(gaps, 3))

# %% [markdown]
# ## What each skill asks for, on one layout of 4 balls
# Number word and target posture per step (11 = base), and the puppet's hand.

# %%
lay = layouts.sample_layouts(jax.random.PRNGKey(3), np.array([4]))
cols = np.asarray(layouts.ball_columns(lay.columns))[0]
print("balls in columns", cols[:4])
for sid, name in enumerate(skills.SKILLS):
    t = skills.targets(lay.columns, np.array([sid]))
    print(f"{sid + 1} {name:14s} trigger {np.asarray(t.trigger[0])} line {float(t.visual[0]):.0f}"
          f"  words {np.asarray(t.number[0])[:6]}  postures {np.asarray(t.gesture[0])[:6]}"
          f"  puppet hand {np.asarray(t.puppet_hand[0])[:6]}")
assert list(np.asarray(skills.targets(lay.columns, np.array([3])).number[0])[:5]) == [1, 2, 3, 4, 4]

# %% [markdown]
# ## The closed loop
# At step t the network sees its own hand where it pointed at step t - 1: here, a perfect
# pointer's frames for the count-with-pointing skill.

# %%
fig, axes = plt.subplots(1, 5, figsize=(15, 1.6))
hands = [postures.BASE] + [int(c) for c in cols[:4]]
for t, (ax, hand) in enumerate(zip(axes, hands)):
    img = render.render(scene, lay.columns[0], lay.keys[0], 1.0, hand)
    ax.imshow(np.asarray(img), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.set_title(f"step {t}", fontsize=9)
    ax.axis("off")
