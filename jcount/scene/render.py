"""Rendering: ball sprites, hand images, the trigger line, and image composition.

The banks (55 ball sprites, 12 hand images, the trigger line) are drawn once in numpy from
the camera and the posture table; images are then composed in JAX from a compact layout:
a weighted sum of sprites plus camera noise (per layout, from its key), then the trigger
line and the hand images (the network's own; the puppet's too, in its condition) added on
top, clipped to [0, 1]. A layout's image with at most one hand is therefore one of 24
variants (line off/on x 12 hand states) of one noisy ball image.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount.scene import camera, kinematics, postures

H, W = camera.HEIGHT, camera.WIDTH
NO_HAND = postures.BASE  # hand index 11: base posture, nothing drawn

NOISE_STD = 0.02          # camera noise (per pixel, Gaussian) before clipping
BALL_GAIN = (0.85, 1.0)   # per-ball brightness, uniform in this range
TRIGGER_ROW = 19          # the visual trigger: one-pixel-high line at the right edge
TRIGGER_COLUMNS = (125, W)
HAND_GREY = (0.30, 0.62)  # silhouette grey at the rim and on the axis of each part
_LIGHT = np.array([-0.35, -0.55, -0.76])  # towards the light, camera frame (up-left, front)
_SUPERSAMPLE = 4


class Scene(NamedTuple):
    """Everything an image is composed from, as arrays (a pytree, passed explicitly)."""
    sprites: jax.Array   # [5 rows, 11 columns, H, W] one ball at each position
    hands: jax.Array     # [12, H, W] hand of each posture; index 11 (base) is empty
    line: jax.Array      # [H, W] the visual-trigger line
    gestures: jax.Array  # [12, 7] postures scaled to [0, 1] (gesture targets)


def _ball_sprite(u: float, v: float, radius: float) -> np.ndarray:
    """An anti-aliased, shaded ball (supersampled), peak brightness about 1."""
    s = _SUPERSAMPLE
    offs = (np.arange(s) + 0.5) / s - 0.5
    yy = (np.arange(H)[:, None] + offs[None, :]).reshape(-1)
    xx = (np.arange(W)[:, None] + offs[None, :]).reshape(-1)
    dx = (xx[None, :] - u) / radius
    dy = (yy[:, None] - v) / radius
    r2 = dx ** 2 + dy ** 2
    inside = r2 < 1.0
    nz = np.sqrt(np.clip(1.0 - r2, 0.0, 1.0))
    light = -_LIGHT / np.linalg.norm(_LIGHT)  # normal points to the camera: -z
    lambert = np.clip(dx * light[0] + dy * light[1] + nz * -light[2], 0.0, 1.0)
    half = light + np.array([0.0, 0.0, 1.0])
    half /= np.linalg.norm(half)
    spec = np.clip(dx * half[0] + dy * half[1] + nz * half[2], 0.0, 1.0) ** 24
    shade = np.clip(0.62 + 0.45 * lambert + 0.3 * spec, 0.0, 1.0) * inside
    return shade.reshape(H, s, W, s).mean(axis=(1, 3))


@functools.cache
def ball_sprites() -> np.ndarray:
    """[5, 11, H, W] float32: one shaded ball at each of the 55 positions."""
    uv, radius = camera.ball_pixels()
    out = np.zeros((camera.N_ROWS, camera.N_COLUMNS, H, W), np.float32)
    for r in range(camera.N_ROWS):
        for c in range(camera.N_COLUMNS):
            out[r, c] = _ball_sprite(uv[r, c, 0], uv[r, c, 1], radius[r, c])
    return out


# Parts of the hand silhouette: (from, to, radius [m]) in the palm frame, or named arm points.
_PALM_PARTS = (
    ((0.012, -0.028, 0.012), (0.012, 0.024, 0.012), 0.015),   # knuckle row
    ((0.022, -0.012, 0.024), (0.022, 0.022, 0.024), 0.015),   # curled middle..little fingers
    ((-0.035, -0.030, 0.010), (0.004, -0.038, 0.024), 0.009),  # thumb
)
_ARM_PARTS = (("elbow", "wrist", 0.026), ("wrist", "palm", 0.023), ("knuckle", "tip", 0.0075))


def hand_parts(q_arm_deg) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The silhouette's capsules (root-frame end points [m], radius [m]) for a posture."""
    pts = kinematics.arm_points(q_arm_deg)
    parts = [(pts[a], pts[b], r) for a, b, r in _ARM_PARTS]
    for a, b, r in _PALM_PARTS:
        parts.append((pts["palm"] + pts["palm_rot"] @ np.array(a),
                      pts["palm"] + pts["palm_rot"] @ np.array(b), r))
    return parts


def _capsule(p0: np.ndarray, p1: np.ndarray, radius: float) -> np.ndarray:
    """Coverage x shading of one projected capsule (radius tapering with depth)."""
    (a, b), (za, zb) = camera.project(np.stack([p0, p1]))
    ra, rb = camera.FOCAL_PX * radius / za, camera.FOCAL_PX * radius / zb
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    pix = np.stack([xx, yy], axis=-1)
    seg = b - a
    t = np.clip(((pix - a) @ seg) / max(seg @ seg, 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(pix - (a + t[..., None] * seg), axis=-1)
    r = ra + t * (rb - ra)
    coverage = np.clip(r - dist + 0.5, 0.0, 1.0)            # analytic anti-aliasing
    axis = np.sqrt(np.clip(1.0 - (dist / np.maximum(r, 1e-6)) ** 2, 0.0, 1.0))
    return coverage * (HAND_GREY[0] + (HAND_GREY[1] - HAND_GREY[0]) * axis)


def hand_image(q_arm_deg) -> np.ndarray:
    """[H, W] grey silhouette of forearm, hand and index finger for one posture."""
    return np.max([_capsule(*part) for part in hand_parts(q_arm_deg)], axis=0)


@functools.cache
def hand_images() -> np.ndarray:
    """[12, H, W] float32: the hand of each pointing posture; base (index 11) draws none."""
    table = postures.posture_table()
    out = np.zeros((postures.N_POSTURES, H, W), np.float32)
    for p in range(camera.N_COLUMNS):
        out[p] = hand_image(table[p])
    return out


def trigger_line() -> np.ndarray:
    line = np.zeros((H, W), np.float32)
    line[TRIGGER_ROW, TRIGGER_COLUMNS[0]:TRIGGER_COLUMNS[1]] = 1.0
    return line


# Alternative renderings of the scene (decisions.md "Beyond the paper": the robustness of
# the findings): (gain of the ball sprites, gain of the hand silhouette), each clipped to
# 1 where frames are composed. "bright": brighter balls (their brightest discs saturate,
# so they also look larger) and a brighter hand (grey 0.45..0.93). Gains change no
# overlay's support, so the local encoder's static plan (``encoders.local``) holds.
RENDERINGS = {"standard": (1.0, 1.0), "bright": (1.3, 1.5)}


@functools.cache
def scene_numpy(targets: str = "limits", rendering: str = "standard"
                ) -> tuple[np.ndarray, ...]:
    balls, hand = RENDERINGS[rendering]
    return (np.minimum(ball_sprites() * np.float32(balls), 1.0).astype(np.float32),
            np.minimum(hand_images() * np.float32(hand), 1.0).astype(np.float32),
            trigger_line(), postures.gesture_targets(targets))


def make_scene(targets: str = "limits", rendering: str = "standard") -> Scene:
    """The scene banks as device arrays; ``targets``: how the gesture targets are scaled
    (``postures.gesture_targets``); ``rendering``: one of ``RENDERINGS``."""
    if rendering not in RENDERINGS:
        raise ValueError(f"unknown rendering {rendering!r}; known: {tuple(RENDERINGS)}")
    return Scene(*(jnp.asarray(a) for a in scene_numpy(targets, rendering)))


def scene_of(cfg) -> Scene:
    """The scene of a run's config (its gesture targets and rendering)."""
    return make_scene(cfg.targets, cfg.rendering)


def render_balls(scene: Scene, layout: jax.Array, key: jax.Array) -> jax.Array:
    """The noisy ball image of one layout [H, W]. layout: [11] int, row per column or -1.

    Per-ball brightness and camera noise come from ``key``, so every time step and every
    variant of this layout share them, as frames of one still scene do."""
    k_gain, k_noise = jax.random.split(key)
    gain = jax.random.uniform(k_gain, (camera.N_COLUMNS,), minval=BALL_GAIN[0],
                              maxval=BALL_GAIN[1])
    weight = (layout[None, :] == jnp.arange(camera.N_ROWS)[:, None]) * gain  # [5, 11]
    # a matmul over (row, column) in the sprites' own order: no transposed copy of the bank
    image = (weight.reshape(-1) @ scene.sprites.reshape(weight.size, -1)).reshape(H, W)
    image = image + NOISE_STD * jax.random.normal(k_noise, image.shape)
    return jnp.clip(image, 0.0, 1.0)


def compose(scene: Scene, balls: jax.Array, visual: jax.Array, hand: jax.Array,
            puppet: jax.Array | int = NO_HAND) -> jax.Array:
    """One camera frame [H, W]: ball image + trigger line (if ``visual``) + the hand of
    posture ``hand`` + the puppet's hand of posture ``puppet`` (11 = none), summed and
    clipped to 1."""
    return jnp.minimum(balls + visual * scene.line + scene.hands[hand] + scene.hands[puppet],
                       1.0)


def render(scene: Scene, layout, key, visual, hand, puppet=NO_HAND) -> jax.Array:
    """``compose(render_balls(...))`` in one call."""
    return compose(scene, render_balls(scene, layout, key), visual, hand, puppet)
