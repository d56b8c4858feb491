"""A pinhole camera looking at the table as the iCub eyes do (decisions.md "The scene").

The camera sits at the iCub's cyclopean eye (head chain of ``kinematics``), looks straight
ahead (the neck undoes the torso yaw) and 25.182 deg down, as in the paper. Its intrinsics
are those of the final 40 x 134 crop: the principal point lies above the crop, which shows
the lower right part of the field of view, where the table in reach of the right arm is.

The 5 x 11 ball positions are placed as the paper placed them: rows at fixed distances on
the table, and in each row the 11 positions where the camera sees them at the same 11 image
columns, so columns line up vertically in the image and farther rows are higher and their
balls smaller.
"""
from __future__ import annotations

import functools

import numpy as np

from jcount.scene import kinematics

HEIGHT, WIDTH = 40, 134
N_ROWS, N_COLUMNS = 5, 11

BALL_RADIUS = 0.02            # table-tennis ball [m]
BALL_Z = 0.10                 # ball centre height in the root frame [m] (table top 0.08)
ROW_FORWARD = np.array([0.36, 0.40, 0.44, 0.48, 0.52])  # row distance ahead of the waist [m]
COLUMN_U = 7.0 + 11.0 * np.arange(N_COLUMNS)            # image column of each ball column [px]
NEAR_ROW_V = 22.0             # image row of the nearest row's ball centres [px]
FOCAL_PX = 75.0               # focal length in crop pixels
TABLE_CENTRE_Y = 0.10         # the nearest row is centred in front of the right shoulder [m]
PITCH_DEG = -kinematics.EYE_TILT_DEG  # looking down


@functools.cache
def _extrinsics() -> tuple[np.ndarray, np.ndarray]:
    p = np.deg2rad(PITCH_DEG)
    z_c = np.array([-np.cos(p), 0.0, -np.sin(p)])  # optical axis: ahead (-x) and down
    x_c = np.array([0.0, 1.0, 0.0])                # image right = the robot's right
    y_c = np.cross(z_c, x_c)                       # image down
    return np.stack([x_c, y_c, z_c]), kinematics.eye_position()


def to_camera(points) -> np.ndarray:
    """Root-frame points [..., 3] -> camera-frame points [..., 3] (z = depth)."""
    rot, centre = _extrinsics()
    return (np.asarray(points, float) - centre) @ rot.T


@functools.cache
def _principal_point() -> tuple[float, float]:
    # cy puts the nearest row's centre line at NEAR_ROW_V; a row on the table at fixed
    # distance projects to one image row because the camera has no roll or yaw.
    c = to_camera(np.array([-ROW_FORWARD[0], TABLE_CENTRE_Y, BALL_Z]))
    return COLUMN_U.mean() - FOCAL_PX * c[0] / c[2], NEAR_ROW_V - FOCAL_PX * c[1] / c[2]


def project(points) -> tuple[np.ndarray, np.ndarray]:
    """Root-frame points [..., 3] -> (pixel (u, v) [..., 2], depth [...]). Pixel centres
    are at integer coordinates, u to the right, v down."""
    c = to_camera(points)
    cx, cy = _principal_point()
    uv = np.stack([cx + FOCAL_PX * c[..., 0] / c[..., 2],
                   cy + FOCAL_PX * c[..., 1] / c[..., 2]], axis=-1)
    return uv, c[..., 2]


def pixel_ray(u: float, v: float) -> np.ndarray:
    """Unit direction (root frame) of the ray through pixel (u, v)."""
    rot, _ = _extrinsics()
    cx, cy = _principal_point()
    d = rot.T @ np.array([(u - cx) / FOCAL_PX, (v - cy) / FOCAL_PX, 1.0])
    return d / np.linalg.norm(d)


@functools.cache
def ball_centres() -> np.ndarray:
    """Root-frame ball centres [5 rows, 11 columns, 3]: row r at ROW_FORWARD[r] ahead, the
    lateral position where the camera sees it at COLUMN_U."""
    _, centre = _extrinsics()
    cx, _ = _principal_point()
    # The image right axis is the root y axis, so at a fixed (forward, height) the depth
    # does not depend on y and u is linear in it.
    row_points = np.stack([-ROW_FORWARD, np.zeros(N_ROWS), np.full(N_ROWS, BALL_Z)], -1)
    depth = to_camera(row_points)[:, 2]
    y = (COLUMN_U[None, :] - cx) * depth[:, None] / FOCAL_PX + centre[1]  # [5, 11]
    forward = np.broadcast_to(ROW_FORWARD[:, None], y.shape)
    return np.stack([-forward, y, np.full_like(y, BALL_Z)], axis=-1)


def ball_pixels() -> tuple[np.ndarray, np.ndarray]:
    """Image centre (u, v) [5, 11, 2] and radius [px] [5, 11] of every ball position."""
    uv, depth = project(ball_centres())
    return uv, FOCAL_PX * BALL_RADIUS / depth
