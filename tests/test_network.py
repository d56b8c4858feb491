"""The network and learning: losses by hand, the fast path against the plain one, finite
differences, the closed gesture loop, and the gesture pre-training mask."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount.config import NetworkConfig
from jcount.engine import evaluation, learning
from jcount.model import encoders, network
from jcount.model.encoders import local
from jcount.scene.skills import N_STEPS, nearest_posture, targets
from jcount.scene import render

from helpers import SMALL, batch as _batch, lively as _lively, once


def test_shapes_and_glorot_init():
    net = NetworkConfig()
    p = network.init_params(jax.random.key(0), net)
    assert net.flat_size() == 19 * 66 * 7 == 8778
    assert p["conv"]["w"].shape == (3, 3, 1, 7)
    assert p["hidden3"]["w"].shape == (8778, 130)
    assert p["hidden4"]["w"].shape == (132, 135) and p["hidden4"]["u"].shape == (135, 135)
    assert p["number"]["w"].shape == (135, 11) and p["gesture"]["w"].shape == (135, 7)
    limit = np.sqrt(6 / (8778 + 130))
    w3 = np.asarray(p["hidden3"]["w"])
    assert np.abs(w3).max() <= limit and np.abs(w3).max() > 0.99 * limit
    # zero biases but the conv layer's, at the calibrated start (calibration4)
    assert np.all(np.asarray(p["conv"]["b"]) == np.float32(-0.2))
    assert all(np.all(np.asarray(layer["b"]) == 0) for name, layer in p.items()
               if name != "conv")


def test_zero_network_losses_by_hand(scene):
    """All weights zero: every step says each word with p = 1/11 and every joint is
    sigmoid(0) = 0.5, so CE = 15 log 11 per sequence and SSE = sum (0.5 - target)^2."""
    params = jax.tree.map(jnp.zeros_like, network.init_params(jax.random.key(0), SMALL))
    batch = _batch()
    ls, out = learning.losses(params, SMALL, scene, batch, "sum", "plain")
    seqs = learning.sequences(batch)
    n_seq = 60
    np.testing.assert_allclose(ls.number, n_seq * N_STEPS * np.log(11), rtol=1e-6)
    goal = np.asarray(scene.gestures)[np.asarray(seqs.targets.gesture)]      # [60, 15, 7]
    np.testing.assert_allclose(ls.gesture, np.sum((0.5 - goal) ** 2), rtol=1e-5)
    mean, _ = learning.losses(params, SMALL, scene, batch, "mean", "plain")
    np.testing.assert_allclose(mean.number, ls.number / n_seq, rtol=1e-6)
    np.testing.assert_allclose(mean.gesture, ls.gesture / n_seq, rtol=1e-6)
    # gesture 0.5 everywhere is nearest one fixed posture, so the hand is that one from t=1
    first = int(out.hand[0, 1])
    assert np.all(np.asarray(out.hand)[:, 0] == render.NO_HAND)
    assert np.all(np.asarray(out.hand)[:, 1:] == first)


def test_closed_loop_draws_the_nearest_posture_of_the_last_gesture(scene):
    params = _lively(network.init_params(jax.random.key(3), SMALL))  # 7 hands
    batch = _batch()
    _, out = learning.losses(params, SMALL, scene, batch)
    tg = learning.sequences(batch).targets
    hand, gesture = np.asarray(out.hand), np.asarray(out.gesture)
    d = ((gesture[:, :, None, :] - np.asarray(scene.gestures)) ** 2).sum(-1)  # [B, 15, 12]
    nearest = d.argmin(-1)
    # every sequence sees its own hand, the puppet's too (drawn in addition)
    assert np.all(hand[:, 0] == render.NO_HAND)
    np.testing.assert_array_equal(hand[:, 1:], nearest[:, :-1])
    assert len(np.unique(hand)) >= 3, "the test needs a lively gesture output"
    puppet = np.asarray(tg.puppet_hand)[np.asarray(batch.skills == 5).repeat(10)]
    assert (puppet != render.NO_HAND).any()


@pytest.mark.parametrize("path", ["local", "variants"])
def test_fast_paths_equal_plain_path(scene, path):
    """Encoding each layout's 24 frames once (in full, or as the plain image plus local
    corrections) gives the plain path's losses, outputs and gradients."""
    net = NetworkConfig()  # the paper's sizes
    params = _lively(network.init_params(jax.random.key(5), net))
    batch = _batch(key=7)

    def grads(path):
        def f(p):
            ls, out = learning.losses(p, net, scene, batch, "sum", path)
            return ls.number + 2.0 * ls.gesture, (ls, out)
        return jax.jit(jax.grad(f, has_aux=True))(params)

    g_fast, (l_fast, o_fast) = grads(path)
    g_plain, (l_plain, o_plain) = once(("closed", "paper net"), lambda: grads("plain"))
    np.testing.assert_array_equal(o_fast.hand, o_plain.hand)
    assert len(np.unique(np.asarray(o_fast.hand))) >= 3
    # puppet sequences whose own hand and the puppet's show together (the pair frames)
    tg = learning.sequences(batch).targets
    both = (np.asarray(o_fast.hand) != render.NO_HAND) & (np.asarray(tg.puppet_hand)
                                                          != render.NO_HAND)
    assert both.sum() >= 5
    np.testing.assert_allclose(l_fast.number, l_plain.number, rtol=1e-6)
    np.testing.assert_allclose(l_fast.gesture, l_plain.gesture, rtol=1e-6)
    np.testing.assert_allclose(o_fast.logits, o_plain.logits, rtol=1e-5, atol=1e-5)
    for (where, a), b in zip(jax.tree_util.tree_leaves_with_path(g_fast),
                             jax.tree.leaves(g_plain)):
        scale = float(jnp.abs(b).max())
        assert scale > 0, where
        np.testing.assert_allclose(a, b, rtol=0, atol=2e-5 * scale, err_msg=str(where))


def test_evaluation_decisions_equal_the_unrolled_outputs(scene):
    """The evaluation's loop, which keeps only each step's number word and nearest
    posture, says and points as the training path's outputs do, and the accuracies
    equal the plain path's."""
    net = NetworkConfig()
    params = _lively(network.init_params(jax.random.key(5), net))
    batch = _batch(key=7)
    seqs = learning.sequences(batch)
    balls = learning.ball_images(scene, batch.layouts)
    said, pointed = jax.jit(lambda p: encoders.decisions(p, net, scene, balls, seqs))(params)
    out = jax.jit(lambda p: encoders.unroll(p, net, scene, balls, seqs))(params)
    np.testing.assert_array_equal(said, jnp.argmax(out.logits, axis=-1))
    np.testing.assert_array_equal(pointed, nearest_posture(out.gesture, scene.gestures))
    assert len(np.unique(np.asarray(pointed))) >= 3
    correct = jax.jit(lambda p, path: evaluation.batch_correct(
        p, net, scene, batch.layouts, encoder=path), static_argnums=1)
    np.testing.assert_array_equal(correct(params, "local"), correct(params, "plain"))


def test_local_plan_covers_every_overlay():
    """Each overlay's box holds every pooled cell it can change; the line and the hands
    of the paper's network are far apart (no joint correction needed)."""
    net = NetworkConfig()
    line_box, hand_boxes, joint = local.variant_boxes(net)
    assert line_box == (8, 10, 61, 66) and hand_boxes[render.NO_HAND] is None
    assert joint == ()
    for box in hand_boxes[:11]:
        r0, r1, c0, c1 = box
        assert r1 == 19 and r0 >= 12 and c1 - c0 <= 13


@pytest.mark.slow
def test_local_path_with_line_and_hand_overlapping(scene):
    """A kernel wide enough that the line's and a hand's boxes overlap: the joint
    correction keeps the local path exact."""
    net = NetworkConfig(filters=2, kernel=9, pool=4, hidden3=12, hidden4=10)
    _, _, joint = local.variant_boxes(net)
    assert joint, "this config must exercise the joint correction"
    params = network.init_params(jax.random.key(1), net)
    balls = learning.ball_images(scene, _batch(n_layouts=2).layouts)
    encode = jax.jit(local.encode_variants, static_argnums=(1, 4), static_argnames="pairs")
    fast = encode(params, net, scene, balls, "local", pairs=True)
    full = encode(params, net, scene, balls, "variants", pairs=True)
    for a, b in zip(fast, full):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_gradients_match_finite_differences(scene):
    """Backpropagation through time (float64, tiny net) against central differences."""
    with jax.enable_x64(True):
        p32 = _lively(network.init_params(jax.random.key(11), SMALL), 4.0, 10.0)
        # A black pixel's convolution is exactly the bias: a zero bias would sit on the
        # ReLU's kink, where a central difference is not a derivative.
        p32["conv"] = dict(p32["conv"], b=jnp.full_like(p32["conv"]["b"], 0.05))
        params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), p32)
        sc = render.Scene(*(jnp.asarray(a, jnp.float64) for a in scene))
        batch = _batch(key=4, skills=(1, 3, 5), n_layouts=3)

        @jax.jit
        def loss(p):
            ls, _ = learning.losses(p, SMALL, sc, batch, "sum")
            return ls.number + ls.gesture

        grad = jax.jit(jax.grad(loss))(params)
        leaves, tree = jax.tree.flatten(params)
        keys = jax.random.split(jax.random.key(2), len(leaves))
        direction = jax.tree.unflatten(tree, [jax.random.normal(k, a.shape, jnp.float64)
                                              for k, a in zip(keys, leaves)])
        eps = 1e-6
        shifted = lambda s: jax.tree.map(lambda a, d: a + s * eps * d, params, direction)
        numeric = (loss(shifted(1.0)) - loss(shifted(-1.0))) / (2 * eps)
        analytic = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad),
                                                      jax.tree.leaves(direction)))
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6)
        # each layer on its own, so no layer's error hides behind another's
        for layer in params:
            d1 = {k: jax.tree.map(lambda a, on=float(k == layer): a * on, v)
                  for k, v in direction.items()}
            num = (loss(jax.tree.map(lambda a, d: a + eps * d, params, d1)) -
                   loss(jax.tree.map(lambda a, d: a - eps * d, params, d1))) / (2 * eps)
            ana = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad[layer]),
                                                     jax.tree.leaves(d1[layer])))
            np.testing.assert_allclose(ana, num, rtol=1e-5, err_msg=layer)


@pytest.mark.slow
def test_gesture_pretraining_mask_leaves_number_layer_bitwise(scene):
    params = _lively(network.init_params(jax.random.key(8), SMALL))
    batch = _batch(skills=(0, 1))
    etas = jnp.asarray([0.3, 0.004], jnp.float32)  # even a nonzero eta_num must not leak
    step = jax.jit(lambda p: learning.sgd_step(p, SMALL, scene, batch, etas, learning.Step(
        train_number=False, encoder="plain"))[0])
    new = step(params)
    for name in ("w", "b"):
        assert np.asarray(new["number"][name]).tobytes() == \
            np.asarray(params["number"][name]).tobytes()
    for layer in ("conv", "hidden3", "hidden4", "gesture"):
        assert not np.array_equal(new[layer]["w"], params[layer]["w"]), layer
    full = jax.jit(lambda p: learning.sgd_step(p, SMALL, scene, _batch(skills=(2,)), etas,
                                               learning.Step(encoder="plain"))[0])
    assert not np.array_equal(full(params)["number"]["w"], params["number"]["w"])


@pytest.mark.slow
def test_sgd_step_is_the_two_rate_update(scene):
    """params - eta_num grad(L_num) - eta_gest grad(L_gest), the two gradients taken
    separately."""
    params = _lively(network.init_params(jax.random.key(9), SMALL))
    batch = _batch(skills=(3, 4))
    etas = jnp.asarray([0.01, 0.003], jnp.float32)
    new, _ = jax.jit(lambda p: learning.sgd_step(p, SMALL, scene, batch, etas,
                                                 learning.Step(encoder="plain")))(params)
    loss = lambda p: learning.losses(p, SMALL, scene, batch, encoder="plain")[0]
    g_num = jax.jit(jax.grad(lambda p: loss(p).number))(params)
    g_ges = jax.jit(jax.grad(lambda p: loss(p).gesture))(params)
    want = jax.tree.map(lambda a, b: -0.01 * a - 0.003 * b, g_num, g_ges)
    got = jax.tree.map(lambda a, b: a - b, new, params)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        scale = float(jnp.abs(b).max())
        assert scale > 0
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-3 * scale)  # float32 rounding


def test_targets_drive_the_number_loss(scene):
    """Cross-entropy is taken at each step's target word (a network that always says the
    target has a far lower loss than one that always says 0)."""
    params = jax.tree.map(jnp.zeros_like, network.init_params(jax.random.key(0), SMALL))
    batch = _batch(skills=(2,))  # recitation: 1, 2, ..., 10, 10, ...
    tg = targets(batch.layouts.columns, jnp.full((10,), 2))
    assert np.asarray(tg.number)[0].tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 10, 10, 10,
                                                 10, 10]
    big = dict(params)
    big["number"] = {"w": params["number"]["w"], "b": jnp.zeros(11).at[10].set(5.0)}
    l_zero = learning.losses(params, SMALL, scene, batch, encoder="plain")[0].number
    l_ten = learning.losses(big, SMALL, scene, batch, encoder="plain")[0].number
    # saying 10 with logit +5 wins at the 6 steps whose target is 10, loses at the other 9
    p10 = np.exp(5) / (np.exp(5) + 10)
    p_other = 1 / (np.exp(5) + 10)
    want = 10 * (6 * -np.log(p10) + 9 * -np.log(p_other))
    np.testing.assert_allclose(l_ten, want, rtol=1e-5)
    np.testing.assert_allclose(l_zero, 10 * 15 * np.log(11), rtol=1e-6)


def test_trigger_init_scale_scales_the_trigger_rows_alone():
    import dataclasses
    from jcount import studies
    net = NetworkConfig()
    base = network.init_params(jax.random.key(3), net)
    big = network.init_params(jax.random.key(3),
                              dataclasses.replace(net, trigger_init_scale=8.0))
    w0, w1 = np.asarray(base["hidden4"]["w"]), np.asarray(big["hidden4"]["w"])
    # the same draw: Hidden 3's rows as they were, the two trigger rows times 8 (exact:
    # a power of two)
    assert (w1[:net.hidden3] == w0[:net.hidden3]).all()
    assert (w1[net.hidden3:] == 8 * w0[net.hidden3:]).all() and w1.shape[0] == net.hidden3 + 2
    for layer in base:
        for leaf in base[layer]:
            if (layer, leaf) != ("hidden4", "w"):
                assert (np.asarray(base[layer][leaf]) == np.asarray(big[layer][leaf])).all()
    # at 1.0 (Glorot's) the digests are those of before the knob; a compiled program
    # never depends on it
    cfg = studies.study_config(2)
    moved = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network,
                                                                 trigger_init_scale=8.0))
    assert "trigger_init_scale" not in cfg._keyed()["network"]
    assert moved.digest() != cfg.digest() and moved.pretraining_key() != cfg.pretraining_key()
    assert network.computed(moved.network) == network.computed(cfg.network)
