"""iCub right-arm kinematics (paper, "Training dataset"; decisions.md "The scene").

The chain is iKin's ``iCubArm("right")`` (iCub v1): three torso links followed by the seven
arm links, standard Denavit-Hartenberg convention, ``H = Rz(q + offset) Tz(d) Tx(a) Rx(alpha)``,
with iKin's base transform ``H0`` from the robot's root frame (x backwards, y to the robot's
right, z up, origin at the waist). The torso is blocked as in the paper (yaw -14 deg). The
index fingertip uses iKin's ``iCubFinger("right_index")`` chain, fully extended.

Everything here is offline numpy: it builds the posture table and the hand images once.
"""
from __future__ import annotations

import numpy as np

# Arm joint names in iCub order (the 7 gesture-output units).
JOINTS = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
          "wrist_prosup", "wrist_pitch", "wrist_yaw")

_D = np.pi / 180.0
# (a [m], d [m], alpha [rad], offset [rad]) per link, iKin iCubArm right, version 1.
_TORSO_DH = np.array([
    (0.032, 0.0, np.pi / 2, 0.0),                 # torso pitch
    (0.0, -0.0055, np.pi / 2, -np.pi / 2),        # torso roll
    (-0.0233647, -0.1433, np.pi / 2, -105 * _D),  # torso yaw
])
_ARM_DH = np.array([
    (0.0, -0.10774, np.pi / 2, -np.pi / 2),       # shoulder pitch
    (0.0, 0.0, -np.pi / 2, -np.pi / 2),           # shoulder roll
    (-0.015, -0.15228, -np.pi / 2, -105 * _D),    # shoulder yaw
    (0.015, 0.0, np.pi / 2, 0.0),                 # elbow
    (0.0, -0.1373, np.pi / 2, -np.pi / 2),        # wrist prosup
    (0.0, 0.0, np.pi / 2, np.pi / 2),             # wrist pitch
    (0.0625, 0.016, 0.0, np.pi),                  # wrist yaw -> palm frame
])
# Joint limits of the 7 arm joints [deg] (iKin iCubArm right, version 1).
JOINT_LIMITS_DEG = np.array([
    (-95.5, 5.0), (0.0, 160.8), (-37.0, 100.0), (5.5, 106.0),
    (-50.0, 50.0), (-65.0, 10.0), (-25.0, 25.0),
])
# Blocked torso (pitch, roll, yaw) [deg], as in the paper.
TORSO_DEG = np.array([0.0, 0.0, -14.0])
# Head: neck (pitch, roll, yaw) [deg]; the neck yaw that undoes the torso yaw so the head
# looks straight ahead (the paper's "head rotated 14 deg").
NECK_DEG = np.array([0.0, 0.0, -14.0])
EYE_TILT_DEG = -25.182  # "eyes set down 25.182 deg"

_H0 = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
# iKin iCubEye: torso yaw link of the head chain, neck pitch/roll/yaw, eye tilt.
_HEAD_DH = np.array([
    (0.00231, -0.1933, -np.pi / 2, -np.pi / 2),
    (0.033, 0.0, np.pi / 2, np.pi / 2),
    (0.0, 0.001, -np.pi / 2, -np.pi / 2),
    (-0.054, 0.0825, -np.pi / 2, np.pi / 2),
    (0.0, 0.034, -np.pi / 2, 0.0),
])
# iKin iCubFinger("right_index"): base frame in the palm frame, then 4 links (all at 0 =
# straight finger).
_INDEX_H0 = np.array([
    [0.898138, 0.439714, 0.0, 0.00245549],
    [-0.43804, 0.89472, 0.087156, -0.025320433],
    [0.038324, -0.078278, 0.996195, -0.010973325],
    [0.0, 0.0, 0.0, 1.0],
])
_INDEX_DH = np.array([
    (0.0148, 0.0, np.pi / 2, 0.0), (0.0259, 0.0, 0.0, 0.0),
    (0.0220, 0.0, 0.0, 0.0), (0.0168, 0.0, -np.pi / 2, 0.0),
])


def dh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """One standard-DH link transform, 4 x 4."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([
        [ct, -st * ca, st * sa, a * ct],
        [st, ct * ca, -ct * sa, a * st],
        [0.0, sa, ca, d],
        [0.0, 0.0, 0.0, 1.0],
    ])


def _chain(h: np.ndarray, table: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
    frames = []
    for (a, d, alpha, offset), qi in zip(table, q):
        h = h @ dh(a, d, alpha, qi + offset)
        frames.append(h)
    return frames


def arm_frames(q_arm_deg) -> list[np.ndarray]:
    """Frames (root frame, 4 x 4) after each of the 7 arm links, torso blocked."""
    torso = _chain(_H0, _TORSO_DH, TORSO_DEG * _D)
    return _chain(torso[-1], _ARM_DH, np.asarray(q_arm_deg, float) * _D)


def index_tip_in_palm() -> np.ndarray:
    """The extended index fingertip frame in the palm frame, 4 x 4."""
    return _chain(_INDEX_H0, _INDEX_DH, np.zeros(4))[-1]


def arm_points(q_arm_deg) -> dict[str, np.ndarray]:
    """Root-frame points of the arm for one posture [deg]: the shoulder, elbow, wrist,
    palm centre, index knuckle and index fingertip, plus the palm frame's rotation."""
    frames = arm_frames(q_arm_deg)
    palm = frames[6]
    knuckle = palm @ _INDEX_H0
    tip = palm @ index_tip_in_palm()
    return {
        "shoulder": frames[0][:3, 3],
        "elbow": frames[3][:3, 3],
        "wrist": frames[4][:3, 3],
        "palm": palm[:3, 3],
        "knuckle": knuckle[:3, 3],
        "tip": tip[:3, 3],
        "finger_dir": knuckle[:3, 0],
        "palm_rot": palm[:3, :3],
    }


def fingertip(q_arm_deg) -> np.ndarray:
    """Root-frame position [m] of the extended index fingertip."""
    return arm_points(q_arm_deg)["tip"]


def eye_position() -> np.ndarray:
    """Root-frame position [m] of the cyclopean eye: the head chain (iKin iCubEye) with
    the blocked torso and the neck turned to look ahead."""
    torso = _chain(_H0, _TORSO_DH[:2], TORSO_DEG[:2] * _D)[-1]
    q = np.concatenate([TORSO_DEG[2:], NECK_DEG, [EYE_TILT_DEG]]) * _D
    return _chain(torso, _HEAD_DH, q)[-1][:3, 3]


def within_limits(q_arm_deg, margin_deg: float = 0.0) -> bool:
    q = np.asarray(q_arm_deg, float)
    lo, hi = JOINT_LIMITS_DEG[:, 0] + margin_deg, JOINT_LIMITS_DEG[:, 1] - margin_deg
    return bool(np.all((q >= lo) & (q <= hi)))


def scale_to_unit(q_arm_deg) -> np.ndarray:
    """Joint angles [deg] scaled to [0, 1] by the joint limits (the gesture targets)."""
    lo, hi = JOINT_LIMITS_DEG[:, 0], JOINT_LIMITS_DEG[:, 1]
    return (np.asarray(q_arm_deg, float) - lo) / (hi - lo)
