"""The 12 arm postures: 11 pointing postures (one per ball column) and "base".

Offline inverse kinematics (scipy) over the iCub right arm of ``kinematics``, torso blocked.
A pointing posture puts the extended index fingertip where the camera sees it just below
the lowest-row ball of its column, with the finger aimed at that ball from a few
centimetres away (pointing, not touching), inside the joint limits. The table ships as
package data (``data/postures.csv``); regenerate it with ``jcount scene
--regenerate-postures`` or ``python -m jcount.scene.postures``.
"""
from __future__ import annotations

import functools
import os
from importlib import resources

import numpy as np
from scipy.optimize import minimize

from jcount.scene import camera, kinematics

N_POSTURES = 12
BASE = 11  # index of the base posture; 0..10 point at columns 0..10
# Arm down beside the body, elbow slightly bent [deg].
BASE_DEG = np.array([0.0, 15.0, 0.0, 15.0, 0.0, 0.0, 0.0])
TIP_GAP_PX = 2.5       # fingertip this far below the lowest-row ball's bottom edge [px]
POINT_DISTANCE = 0.06  # fingertip-to-ball distance: pointing, not touching [m]
AIM_WEIGHT = 2.0
WRIST_BELOW_PX = camera.HEIGHT + 15.0  # the wrist is out of view, below the image [px]
LIMIT_MARGIN_DEG = 3.0  # keep solutions this far inside every joint limit
# A natural pointing arm: the first IK start and the prior of every column [deg].
_REST_DEG = np.array([-20.0, 10.0, 45.0, 70.0, 0.0, -20.0, 0.0])

_LO, _HI = kinematics.JOINT_LIMITS_DEG.T + np.array([[LIMIT_MARGIN_DEG], [-LIMIT_MARGIN_DEG]])
_HALF_RANGE = np.ptp(kinematics.JOINT_LIMITS_DEG, 1) / 2

_DATA = "postures.csv"


def tip_targets() -> np.ndarray:
    """Image position (u, v) [11, 2] where each pointing posture's fingertip must land."""
    uv, radius = camera.ball_pixels()
    return np.stack([uv[0, :, 0], uv[0, :, 1] + radius[0] + TIP_GAP_PX], axis=-1)


@functools.cache
def tip_points() -> np.ndarray:
    """Root-frame fingertip targets [11, 3]: on the camera ray through ``tip_targets``,
    ``POINT_DISTANCE`` from the column's lowest-row ball."""
    _, centre = camera._extrinsics()
    out = np.zeros((camera.N_COLUMNS, 3))
    for c, (u, v) in enumerate(tip_targets()):
        d = camera.pixel_ray(u, v)
        ball = camera.ball_centres()[0, c]
        # |centre + s d - ball| = POINT_DISTANCE, the root nearer the camera.
        w = centre - ball
        b, cc = d @ w, w @ w - POINT_DISTANCE ** 2
        out[c] = centre + (-b - np.sqrt(b * b - cc)) * d
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(np.linalg.norm(v), 1e-12)


def _pointing_cost(q: np.ndarray, column: int) -> float:
    pts = kinematics.arm_points(q)
    ball = camera.ball_centres()[0, column]
    tip_err = 1e5 * np.sum((pts["tip"] - tip_points()[column]) ** 2)  # 1 ~ (3 mm)^2
    # The forearm enters from the bottom of the image: the wrist is seen below it.
    (_, wrist_v), _ = camera.project(pts["wrist"])
    from_below = np.maximum(WRIST_BELOW_PX - wrist_v, 0.0)            # [px]
    aim = 1.0 - pts["finger_dir"] @ _unit(ball - pts["tip"])           # 0 = aimed at it
    outside = np.maximum(_LO - q, 0.0) + np.maximum(q - _HI, 0.0)     # [deg]
    prior = np.sum(((q - _REST_DEG) / _HALF_RANGE) ** 2)
    return (tip_err + AIM_WEIGHT * aim + 0.1 * from_below ** 2 + 3.0 * prior
            + np.sum(outside ** 2))


def solve_pointing(column: int, start: np.ndarray, n_starts: int = 6) -> np.ndarray:
    """The pointing posture [deg] for one column: the best of a few starts near ``start``
    (a neighbouring column's posture), so neighbouring postures stay alike."""
    bounds = list(map(tuple, kinematics.JOINT_LIMITS_DEG))
    rng = np.random.default_rng(column)
    lo, hi = kinematics.JOINT_LIMITS_DEG.T
    starts = [start] + [np.clip(start + rng.normal(0.0, 15.0, 7), lo, hi)
                        for _ in range(n_starts - 1)]
    best = min((minimize(_pointing_cost, s, args=(column,), method="L-BFGS-B", bounds=bounds)
                for s in starts), key=lambda r: r.fun)
    return best.x


def solve_postures() -> np.ndarray:
    """The 12 x 7 posture table [deg]: rows 0..10 point at columns 0..10, row 11 is base.
    Column 0 starts from a natural pointing arm; the others are solved left to right, each
    from its neighbour's solution."""
    table = np.zeros((N_POSTURES, 7))
    start = _REST_DEG
    for c in range(camera.N_COLUMNS):
        table[c] = start = solve_pointing(c, start)
    table[BASE] = BASE_DEG
    return table


def write_postures(table: np.ndarray, path: str | os.PathLike) -> None:
    """Write the table as CSV, atomically (temp file + rename)."""
    header = "posture," + ",".join(kinematics.JOINTS)
    names = [f"column_{c}" for c in range(camera.N_COLUMNS)] + ["base"]
    lines = [header] + [n + "," + ",".join(f"{v:.4f}" for v in row)
                        for n, row in zip(names, table)]
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(tmp, path)


def data_path() -> str:
    return str(resources.files("jcount.scene") / "data" / _DATA)


@functools.cache
def posture_table() -> np.ndarray:
    """The shipped 12 x 7 table of joint angles [deg]."""
    table = np.loadtxt(data_path(), delimiter=",", skiprows=1,
                       usecols=range(1, 8), ndmin=2)
    if table.shape != (N_POSTURES, 7):
        raise ValueError(f"{data_path()}: expected a 12 x 7 posture table, got {table.shape}")
    return table


TARGET_SCALINGS = ("limits", "range")


def gesture_targets(scaling: str = "limits") -> np.ndarray:
    """The gesture targets [12, 7]: the 12 postures' angles scaled per joint onto [0, 1],
    by the joint limits ("limits") or by the postures' own range ("range": a min-max
    normalisation of the collected angles, which spreads neighbouring columns 2-3x
    further apart; decisions.md "The scene", chosen by calibration)."""
    deg = posture_table()
    if scaling == "limits":
        return kinematics.scale_to_unit(deg).astype(np.float32)
    if scaling == "range":
        low, high = deg.min(0), deg.max(0)
        return ((deg - low) / (high - low)).astype(np.float32)
    raise ValueError(f"unknown target scaling {scaling!r}; known: {TARGET_SCALINGS}")


def main() -> None:
    table = solve_postures()
    write_postures(table, data_path())
    print(f"wrote {data_path()}")


if __name__ == "__main__":
    main()
