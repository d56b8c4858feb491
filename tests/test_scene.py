"""Kinematics, camera, posture table and rendering (decisions.md "The scene")."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount.scene import camera, kinematics, layouts, postures, render


def test_dh_link_by_hand():
    # a = 1, d = 2, alpha = 90 deg, theta = 90 deg: x -> y, z -> -x ... worked out by hand
    h = kinematics.dh(1.0, 2.0, np.pi / 2, np.pi / 2)
    np.testing.assert_allclose(h, [[0, 0, 1, 0], [1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 0, 1]],
                               atol=1e-12)


def test_arm_geometry_matches_icub_link_lengths():
    pts = kinematics.arm_points(np.zeros(7))
    # upper arm 0.15228 + the 0.015 offsets, forearm 0.1373 (iKin iCubArm v1)
    upper = np.linalg.norm(pts["elbow"] - pts["shoulder"])
    forearm = np.linalg.norm(pts["wrist"] - pts["elbow"])
    assert upper == pytest.approx(np.hypot(0.15228, 0.015), abs=2e-3)
    assert forearm == pytest.approx(np.hypot(0.1373, 0.015), abs=1e-3)
    # extended index finger: 0.0148 + 0.0259 + 0.022 + 0.0168 from its knuckle
    assert np.linalg.norm(pts["tip"] - pts["knuckle"]) == pytest.approx(0.0795, abs=1e-6)
    # the right shoulder is on the robot's right (+y), above the waist
    assert pts["shoulder"][1] > 0.05 and pts["shoulder"][2] > 0.1


def test_postures_within_joint_limits():
    table = postures.posture_table()
    assert table.shape == (12, 7)
    for q in table:
        assert kinematics.within_limits(q), q
    targets = postures.gesture_targets()
    assert targets.min() >= 0.0 and targets.max() <= 1.0
    # 12 distinct postures
    d = np.linalg.norm(targets[:, None] - targets[None], axis=-1)
    assert d[~np.eye(12, dtype=bool)].min() > 0.02


def test_fingertip_over_its_own_column():
    uv_balls, radius = camera.ball_pixels()
    for c in range(11):
        (u, v), _ = camera.project(kinematics.fingertip(postures.posture_table()[c]))
        # nearer to its own column than to any other, and just below the lowest-row ball
        assert np.argmin(np.abs(camera.COLUMN_U - u)) == c
        assert abs(u - camera.COLUMN_U[c]) < 0.5
        assert uv_balls[0, c, 1] + radius[0, c] < v < uv_balls[0, c, 1] + radius[0, c] + 5
    # base: the hand is down beside the body, out of view
    (u, v), _ = camera.project(kinematics.fingertip(postures.BASE_DEG))
    assert not (0 <= u < camera.WIDTH and 0 <= v < camera.HEIGHT)


def test_columns_line_up_and_far_rows_higher_and_smaller():
    uv, radius = camera.ball_pixels()
    np.testing.assert_allclose(uv[..., 0], np.broadcast_to(camera.COLUMN_U, (5, 11)), atol=1e-9)
    assert np.all(np.diff(uv[:, :, 1], axis=0) < -2)   # row r+1 higher in the image
    assert np.all(np.diff(radius, axis=0) < 0)         # and smaller
    assert np.all(uv[..., 1] - radius > 0)
    assert np.all(uv[..., 0] - radius > 0)
    assert np.all(uv[..., 0] + radius < render.TRIGGER_COLUMNS[0])  # room for the line
    # the ball centres lie on the table, one row at one distance
    c = camera.ball_centres()
    np.testing.assert_allclose(c[..., 2], camera.BALL_Z)
    np.testing.assert_allclose(c[..., 0], -camera.ROW_FORWARD[:, None] + 0 * c[..., 0])


def test_ball_sprites():
    s = render.ball_sprites()
    uv, radius = camera.ball_pixels()
    assert s.shape == (5, 11, 40, 134) and s.dtype == np.float32
    for r, c in [(0, 0), (2, 5), (4, 10)]:
        sprite = s[r, c]
        v, u = np.unravel_index(np.argmax(sprite), sprite.shape)
        assert abs(u - uv[r, c, 0]) <= radius[r, c] and abs(v - uv[r, c, 1]) <= radius[r, c]
        assert 0.75 < sprite.max() <= 1.0
        # anti-aliased: an edge of partly covered pixels; area ~ pi r^2 x mean shade
        assert ((sprite > 0.02) & (sprite < 0.5)).sum() >= 4
        assert sprite.sum() == pytest.approx(np.pi * radius[r, c] ** 2 * 0.85, rel=0.25)
        assert (sprite > 0).sum() <= np.pi * (radius[r, c] + 1.5) ** 2


def test_hand_images_lowest_bright_pixels_under_their_column():
    hands = render.hand_images()
    assert hands.shape == (12, 40, 134)
    assert hands[postures.BASE].max() == 0.0
    tips = postures.tip_targets()
    for c in range(11):
        mask = hands[c] > 0.15
        assert mask.any()
        rows = np.nonzero(mask.any(axis=1))[0]
        top = rows.min()  # the fingertip: the hand's highest pixel in the image
        u_top = np.nonzero(mask[top])[0].mean()
        assert abs(u_top - camera.COLUMN_U[c]) < 2.0
        assert abs(top - tips[c, 1]) < 2.0
        # it enters from the bottom of the image
        assert mask[-1].any()
        # and its highest point lies under its own column, not a neighbour's
        assert np.argmin(np.abs(camera.COLUMN_U - u_top)) == c


def test_trigger_line(scene):
    line = np.asarray(scene.line)
    assert line.sum() == render.TRIGGER_COLUMNS[1] - render.TRIGGER_COLUMNS[0]
    assert np.nonzero(line.any(1))[0].tolist() == [render.TRIGGER_ROW]  # one pixel high
    assert line[:, -1].any()                                           # at the right edge


def test_same_key_same_image_other_key_other_image(scene):
    lay = layouts.sample_layouts(jax.random.PRNGKey(0), np.array([5, 5]))
    f = jax.jit(render.render_balls)
    a = f(scene, lay.columns[0], lay.keys[0])
    b = f(scene, lay.columns[0], lay.keys[0])
    c = f(scene, lay.columns[0], lay.keys[1])
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert float(jnp.abs(a - c).max()) < 0.3  # same balls, other noise and brightness
    assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0


def test_compose_sum_clipped_and_vmappable(scene):
    lay = layouts.sample_layouts(jax.random.PRNGKey(1), np.arange(1, 11))
    balls = jax.vmap(render.render_balls, (None, 0, 0))(scene, lay.columns, lay.keys)
    hands = jnp.arange(10) % 12
    visual = (jnp.arange(10) % 2).astype(jnp.float32)
    imgs = jax.jit(jax.vmap(render.compose, (None, 0, 0, 0)))(scene, balls, visual, hands)
    want = np.minimum(np.asarray(balls) + np.asarray(visual)[:, None, None] * np.asarray(scene.line)
                      + np.asarray(scene.hands)[np.asarray(hands)], 1.0)
    np.testing.assert_allclose(imgs, want, atol=1e-6)
    assert imgs.shape == (10, 40, 134)
    # a layout's image shows exactly its balls: brightness near each ball centre
    uv, _ = camera.ball_pixels()
    cols = np.asarray(lay.columns)
    for i in range(10):
        for c in range(11):
            r = cols[i, c]
            for rr in range(5):
                u, v = np.round(uv[rr, c]).astype(int)
                bright = np.asarray(balls)[i, v, u] > 0.5
                assert bright == (r == rr), (i, c, rr)


def test_ik_reproduces_the_shipped_posture():
    # column 0 is solved first, from the natural arm: the solver gives the shipped row
    q = postures.solve_pointing(0, postures._REST_DEG)
    np.testing.assert_allclose(q, postures.posture_table()[0], atol=0.05)
    assert postures._pointing_cost(q, 0) < 10.0
