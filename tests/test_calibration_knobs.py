"""The unknowns that calibration sets (decisions.md "Calibration"): training's hand feedback,
the gesture targets' scaling, the optimizers, the rate multiplier; each checked by hand,
and the fast path against the plain one."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount import JcountError
from jcount.config import UNCALIBRATED, Config
from jcount.engine import learning, optim, programs
from jcount.model import encoders, network
from jcount.scene.skills import SKILLS
from jcount.scene import postures, render

from helpers import SMALL, batch as _batch, lively as _lively, once


def test_teacher_forcing_shows_the_last_targets_hand(scene):
    batch = _batch()
    seqs = learning.sequences(batch)
    params = _lively(network.init_params(jax.random.key(3), SMALL))
    balls = learning.ball_images(scene, batch.layouts)
    unroll = jax.jit(lambda p, fb: encoders.unroll(p, SMALL, scene, balls, seqs, feedback=fb),
                     static_argnums=1)
    out = unroll(params, "teacher")
    tg = seqs.targets
    hand, gesture = np.asarray(out.hand), np.asarray(tg.gesture)
    assert np.all(hand[:, 0] == render.NO_HAND)
    np.testing.assert_array_equal(hand[:, 1:], gesture[:, :-1])
    # a puppet sequence's own target is base: only the puppet's hand shows
    puppet = slice(SKILLS.index("puppet") * 10, SKILLS.index("puppet") * 10 + 10)
    assert np.all(hand[puppet] == render.NO_HAND)
    # a pointing sequence of n balls: hands at c_1..c_n from t = 1, then none
    i = SKILLS.index("pointing") * 10 + 3                  # 4 balls
    cols = np.flatnonzero(np.asarray(batch.layouts.columns[3]) >= 0)
    assert hand[i].tolist() == [11, *cols.tolist(), *[11] * (14 - len(cols))]
    # closed feedback draws another hand for this network
    closed = unroll(params, "closed")
    assert not np.array_equal(np.asarray(closed.hand), hand)


def test_teacher_forced_fast_paths_refuse_a_pointing_puppet(scene, monkeypatch):
    """Their frame table has no two-hand frames under teacher forcing: were a puppet
    sequence to point, its own hand would be dropped. Make it point: they refuse, and
    the plain path shows both hands."""
    from jcount.scene import skills
    assert skills.own_and_puppet_hands() == ()
    monkeypatch.setattr(skills, "_POINTS", skills._POINTS | skills._PUPPET)
    assert skills.own_and_puppet_hands() == ("puppet",)
    batch = _batch(skills=(SKILLS.index("puppet"),))
    seqs = learning.sequences(batch)
    params = network.init_params(jax.random.key(3), SMALL)
    balls = learning.ball_images(scene, batch.layouts)
    for path in ("local", "variants"):
        with pytest.raises(ValueError, match="puppet"):
            encoders.unroll(params, SMALL, scene, balls, seqs, encoder=path,
                            feedback="teacher")
    out = encoders.unroll(params, SMALL, scene, balls, seqs, encoder="plain",
                          feedback="teacher")
    both = (np.asarray(out.hand) != render.NO_HAND) & (
        np.asarray(seqs.targets.puppet_hand) != render.NO_HAND)
    assert both.any()


@pytest.mark.parametrize("path", ["local", "variants"])
def test_teacher_forced_fast_paths_equal_plain(scene, path):
    params = _lively(network.init_params(jax.random.key(5), SMALL))
    batch = _batch(key=7)

    def grads(path):
        def f(p):
            ls, out = learning.losses(p, SMALL, scene, batch, "sum", path, "teacher")
            return ls.number + 2.0 * ls.gesture, (ls, out)
        return jax.jit(jax.grad(f, has_aux=True))(params)

    (g_fast, (l_fast, o_fast)) = grads(path)
    (g_plain, (l_plain, o_plain)) = once(("teacher", "plain"), lambda: grads("plain"))
    np.testing.assert_array_equal(o_fast.hand, o_plain.hand)
    np.testing.assert_allclose(l_fast.number, l_plain.number, rtol=1e-6)
    np.testing.assert_allclose(l_fast.gesture, l_plain.gesture, rtol=1e-6)
    for a, b in zip(jax.tree.leaves(g_fast), jax.tree.leaves(g_plain)):
        scale = float(jnp.abs(b).max())
        assert scale > 0
        # float32 sums over some 10^4 cells in a different order (the conv bias's)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4 * scale)


def test_mix_shows_each_sequence_its_own_feedback(scene):
    """Scheduled sampling: the sequences ``closed`` marks see the closed loop's hands, the
    others the teacher's; all closed is the closed loop, none is teacher forcing."""
    batch = _batch()
    seqs = learning.sequences(batch)
    params = _lively(network.init_params(jax.random.key(3), SMALL))
    balls = learning.ball_images(scene, batch.layouts)
    n = seqs.layout.shape[0]
    closed = jnp.arange(n) % 3 == 0
    unroll = jax.jit(lambda c, fb: encoders.unroll(params, SMALL, scene, balls, seqs,
                                                   feedback=fb, closed=c).hand,
                     static_argnums=1)
    run = lambda fb, c=None: np.asarray(unroll(c, fb))
    teacher, loop, mix = run("teacher"), run("closed"), run("mix", closed)
    c = np.asarray(closed)
    np.testing.assert_array_equal(mix[c], loop[c])
    np.testing.assert_array_equal(mix[~c], teacher[~c])
    assert not np.array_equal(teacher, loop)
    np.testing.assert_array_equal(run("mix", jnp.ones(n, bool)), loop)
    np.testing.assert_array_equal(run("mix", jnp.zeros(n, bool)), teacher)
    with pytest.raises(ValueError, match="needs the closed sequences"):
        run("mix")


@pytest.mark.parametrize("path", ["local", "variants"])
def test_mixed_fast_paths_equal_plain(scene, path):
    """A mix's gradients, the puppet's sub-batch included (its closed sequences need the
    two-hand frames), by the fast paths and by the plain one."""
    params = _lively(network.init_params(jax.random.key(5), SMALL))
    batch = _batch(key=7)
    n = learning.sequences(batch).layout.shape[0]
    closed = jax.random.bernoulli(jax.random.key(1), 0.5, (n,))

    def grads(path):
        def f(p):
            ls, out = learning.losses(p, SMALL, scene, batch, "sum", path, "mix", closed)
            return ls.number + 2.0 * ls.gesture, (ls, out)
        return jax.jit(jax.grad(f, has_aux=True))(params)

    (g_fast, (l_fast, o_fast)) = grads(path)
    (g_plain, (l_plain, o_plain)) = once(("mix", "plain"), lambda: grads("plain"))
    np.testing.assert_array_equal(o_fast.hand, o_plain.hand)
    np.testing.assert_allclose(l_fast.gesture, l_plain.gesture, rtol=1e-6)
    for a, b in zip(jax.tree.leaves(g_fast), jax.tree.leaves(g_plain)):
        scale = float(jnp.abs(b).max())
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4 * scale)


def test_the_mix_draws_its_share():
    from jcount.engine import programs
    key = jax.random.PRNGKey(0)
    draws = np.stack([np.asarray(programs.closed_sequences(key, 0.25, it, 40))
                      for it in range(50)])
    assert abs(draws.mean() - 0.25) < 0.04                      # 2000 draws: sd 0.01
    assert not np.array_equal(draws[0], draws[1])               # each iteration its own
    np.testing.assert_array_equal(programs.closed_sequences(key, 0.25, 7, 40), draws[7])
    assert not np.asarray(programs.closed_sequences(key, 0.0, 3, 40)).any()
    assert np.asarray(programs.closed_sequences(key, 1.0, 3, 40)).all()


def test_range_targets_span_each_joint():
    limits, spread = postures.gesture_targets("limits"), postures.gesture_targets("range")
    np.testing.assert_allclose(spread.min(0), 0, atol=1e-6)
    np.testing.assert_allclose(spread.max(0), 1, atol=1e-6)
    # the same postures, each joint stretched: an affine map per joint
    for j in range(7):
        slope = np.polyfit(limits[:, j], spread[:, j], 1)[0]
        np.testing.assert_allclose(limits[:, j] * slope - limits[:, j].min() * slope,
                                   spread[:, j], atol=1e-5)
    np.testing.assert_array_equal(render.make_scene("range").gestures, spread)
    with pytest.raises(ValueError, match="unknown target scaling"):
        postures.gesture_targets("unit")


@pytest.mark.slow
def test_adam_steps_by_hand(scene):
    """Two Keras Adam steps per loss: m, v, and alpha_t = eta sqrt(1 - b2^t) / (1 - b1^t),
    step m / (sqrt(v) + eps), the number and gesture losses with states of their own.

    Tolerances, from float32 (u = 2^-24):
    - The gradient the step used, recovered from its m, against ``jax.grad`` of the same
      loss, compiled too: the same float32 computation up to XLA's order of summation. A
      sum of n terms taken in another order moves by about sqrt(n) u of its terms'
      absolute sum (Higham's statistical bound); the longest sum here (a conv bias: 20
      sequences x 15 steps x 5016 cells, n = 1.5e6) gives 7e-5, and we allow 4x that of
      each leaf's largest gradient (the initial network has no large cancellations).
      Not the "lively" closed-loop network of the other tests: its recurrence x10 and
      closed loop amplify a one-ulp difference of the forward pass some 10^4-fold (the
      gesture outputs of an uncompiled and a compiled pass differ by 2.4e-3), so two
      correct gradients of it differ by 1 %, a property of that network, not of Adam.
    - v from the used gradient: three float32 roundings of non-negative terms, 4u; and
      the used gradient is only as good as m's rounding, 2u (|m_t| + b1 |m_t-1|) / (1 -
      b1), which enters both checks.
    - The new parameters from m and v: about eight float32 operations, each within u of
      its result, so 16u of |p| + |the step| elementwise; and alpha_t's 1 - b^t, whose
      b^t is rounded to u b^t before the subtraction cancels it (b2 = 0.999: 1 - b2^2 is
      only good to u b2^2 / (1 - b2^2) = 500u), so each step's term also gets that much
      relative error: u (b1^t / (1 - b1^t) + b2^t / (2 (1 - b2^t))). The constants are
      the float32 values the step computes with (Python's 1 - b rounded, for the moments'
      1 - b)."""
    u = 2.0 ** -24
    params = network.init_params(jax.random.key(9), SMALL)
    batches = [_batch(key=2, skills=(2, 3)), _batch(key=4, skills=(1, 4))]
    rates = {"number": 0.01, "gesture": 0.003}
    etas = jnp.asarray([rates["number"], rates["gesture"]], jnp.float32)
    step = jax.jit(lambda p, s, b: learning.train_step(
        p, s, SMALL, scene, b, etas, learning.Step(optimizer="adam", feedback="teacher",
                                                   encoder="plain")))
    f32 = lambda c: float(np.float32(c))
    b1, b2, eps = (f32(c) for c in optim.ADAM)
    c1_, c2_ = f32(1 - optim.ADAM[0]), f32(1 - optim.ADAM[1])
    f64 = lambda tree: [np.asarray(a, np.float64) for a in jax.tree.leaves(tree)]
    state = learning.init_opt_state(params, learning.Step(optimizer="adam"))
    p = params
    for t, batch in enumerate(batches, start=1):
        new, new_state, _ = step(p, state, batch)
        assert int(new_state["step"]) == t
        cancel = b1 ** t / (1 - b1 ** t) + b2 ** t / (2 * (1 - b2 ** t))
        loss = lambda q, i: learning.losses(q, SMALL, scene, batch, encoder="plain",
                                            feedback="teacher")[0][i]
        grads = {name: jax.jit(jax.grad(loss), static_argnums=1)(p, i)
                 for i, name in enumerate(("number", "gesture"))}
        want, size = f64(p), [np.abs(a) for a in f64(p)]
        for name in ("number", "gesture"):
            m0, v0 = f64(state[name]["m"]), f64(state[name]["v"])
            m1, v1 = f64(new_state[name]["m"]), f64(new_state[name]["v"])
            for a0, a1, c0, c1, g in zip(m0, m1, v0, v1, f64(grads[name])):
                used = (a1 - b1 * a0) / c1_              # the gradient the step used
                off = 2 * u * (np.abs(a1) + b1 * np.abs(a0)) / c1_     # m's own rounding
                assert np.all(np.abs(used - g) <= 4 * 1225 * u * np.abs(g).max() + off)
                want_v = b2 * c0 + c2_ * used ** 2
                assert np.all(np.abs(c1 - want_v) <= 4 * u * want_v
                              + 2 * c2_ * np.abs(used) * off + 1e-30)
            alpha = rates[name] * np.sqrt(1 - b2 ** t) / (1 - b1 ** t)
            delta = [alpha * m / (np.sqrt(v) + eps) for m, v in zip(m1, v1)]
            want = [w - d for w, d in zip(want, delta)]
            size = [s + (1 + cancel) * np.abs(d) for s, d in zip(size, delta)]
        for a, b, s in zip(f64(new), want, size):
            assert np.all(np.abs(a - b) <= 16 * u * s), np.abs(a - b).max()
        p, state = new, new_state


@pytest.mark.slow
def test_adam_in_gesture_pretraining_leaves_the_number_layer(scene):
    params = network.init_params(jax.random.key(1), SMALL)
    state = learning.init_opt_state(params, learning.Step(optimizer="adam"))
    new, state, _ = learning.train_step(params, state, SMALL, scene, _batch(skills=(0, 1)),
                                        jnp.asarray([0.0, 0.004]),
                                        learning.Step(train_number=False, optimizer="adam",
                                                      encoder="plain"))
    assert np.asarray(new["number"]["w"]).tobytes() == \
        np.asarray(params["number"]["w"]).tobytes()
    assert not np.array_equal(new["hidden3"]["w"], params["hidden3"]["w"])


def test_sgd_momentum_is_the_velocity_of_the_two_rate_step(scene):
    """v1 = s(p0), p1 = p0 - v1; v2 = mu v1 + s(p1), p2 = p1 - v2, with s the plain SGD
    step at a point. (Through the plain encoder: the optimizer's algebra is the same
    whatever computes the gradients, and it compiles in a fifth of the local path's
    time.)"""
    params = _lively(network.init_params(jax.random.key(2), SMALL))
    etas = jnp.asarray([0.01, 0.003], jnp.float32)
    batches = [_batch(key=2, skills=(2, 3)), _batch(key=4, skills=(1, 4))]
    sgd, momentum = learning.Step(encoder="plain"), learning.Step(encoder="plain", momentum=0.9)
    plain = jax.jit(lambda p, b: jax.tree.map(lambda a, c: a - c, p, learning.sgd_step(
        p, SMALL, scene, b, etas, sgd)[0]))
    step = jax.jit(lambda p, st, b: learning.train_step(p, st, SMALL, scene, b, etas,
                                                        momentum))
    state = learning.init_opt_state(params, momentum)
    p1, state, _ = step(params, state, batches[0])
    p2, state, _ = step(p1, state, batches[1])
    v1 = plain(params, batches[0])
    v2 = jax.tree.map(lambda a, b: 0.9 * a + b, v1, plain(p1, batches[1]))
    for got, want in ((p1, jax.tree.map(lambda a, v: a - v, params, v1)),
                      (p2, jax.tree.map(lambda a, v: a - v, p1, v2))):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(state["velocity"]["hidden3"]["w"], v2["hidden3"]["w"],
                               rtol=0, atol=1e-7)


@pytest.mark.parametrize("change, message", [
    ({"feedback": "open"}, "feedback: must be one of closed, teacher, mix"),
    ({"feedback": "mix", "closed_share": 1.5}, "closed_share: is a probability"),
    ({"closed_share": 0.5}, "closed_share: is the mix's share"),
    ({"targets": "unit"}, "targets: must be one of limits, range"),
    ({"optimizer": "rmsprop"}, "optimizer: must be one of sgd, adam"),
    ({"momentum": 1.0}, "momentum: must be in [0, 1)"),
    ({"optimizer": "adam", "momentum": 0.9}, "momentum: is sgd's"),
    ({"rate_scale": 0.0}, "rate_scale: must be > 0"),
])
def test_bad_knobs_name_the_field(change, message):
    with pytest.raises(JcountError) as e:
        Config(**change)
    assert message in str(e.value)


def test_a_frozen_number_layer_has_no_number_rate():
    from jcount import studies
    cfg = studies.pretraining_config("quick")
    bad = dataclasses.replace(cfg.pretraining[0], eta_num=0.001)
    with pytest.raises(JcountError, match="gesture_pretraining.*eta_num must be 0"):
        dataclasses.replace(cfg, pretraining=(bad,) + cfg.pretraining[1:])


def test_knobs_key_the_pretraining_and_rate_scale_multiplies_the_rates():
    cfg = Config(**UNCALIBRATED)
    keys = {dataclasses.replace(cfg, **change).pretraining_key() for change in (
        {"feedback": "teacher"}, {"targets": "range"}, {"optimizer": "adam"},
        {"momentum": 0.5}, {"rate_scale": 2.0}, {"feedback": "mix", "closed_share": 0.25},
        {"feedback": "mix", "closed_share": 0.5})}
    assert len(keys | {cfg.pretraining_key()}) == 8
    # a config without the mix reads as before the field existed
    assert "closed_share" not in cfg.to_dict()
    from jcount import studies
    pre = studies.pretraining_config("quick", **UNCALIBRATED)
    assert programs.stage_etas(pre, pre.pretraining[1]) == (0.002, 0.001)
    doubled = dataclasses.replace(pre, rate_scale=2.0)
    assert programs.stage_etas(doubled, pre.pretraining[1]) == (0.004, 0.002)


def test_warmups_ramp_the_shared_layers_and_the_heads_apart():
    """(it + 1) / K for the first K iterations, then exactly 1; and 1 throughout at
    K = 0. ``apply`` scales every layer's step by the first factor but the heads', which
    take the second."""
    ramp = [float(learning.ramp(4, it)) for it in range(6)]
    assert ramp == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert [float(learning.ramp(0, it)) for it in range(3)] == [1.0, 1.0, 1.0]
    assert learning.ramp(jnp.asarray([4.0, 0.0]), 1).tolist() == [0.5, 1.0]
    params = {layer: {"w": jnp.full((2,), 3.0)}
              for layer in ("conv", "hidden3", "hidden4", "number", "gesture")}
    step = jax.tree.map(lambda a: jnp.full_like(a, 2.0), params)
    new = learning.apply(params, step, None, True, jnp.asarray([0.25, 0.5]))
    assert {layer: float(v["w"][0]) for layer, v in new.items()} == {
        "conv": 2.5, "hidden3": 2.5, "hidden4": 2.5, "number": 2.0, "gesture": 2.0}
    # the number layer stays where the stage does not train it
    assert float(learning.apply(params, step, None, False, jnp.asarray([0.25, 0.5]))
                 ["number"]["w"][0]) == 3.0


def test_shared_warmup_reaches_the_chunk_as_a_value():
    """A stage's warm-ups are each run's traced values (sweep points differing in them
    share a program), and their config fields are checked."""
    from jcount import studies
    cfg = studies.pretraining_config("quick")
    stage = dataclasses.replace(cfg.pretraining[1], shared_warmup=300)
    cfg = dataclasses.replace(cfg, pretraining=(cfg.pretraining[0], stage))
    assert programs.run_values(cfg, stage, 3).warmup.tolist() == [[300.0, 0.0]] * 3
    assert programs.run_values(cfg, cfg.pretraining[0], 2).warmup.tolist() == [[0.0] * 2] * 2
    heads = dataclasses.replace(stage, shared_warmup=0, head_warmup=100)
    assert programs.program(cfg, heads).ramped
    assert programs.run_values(cfg, heads, 1).warmup.tolist() == [[0.0, 100.0]]
    # one program for every length of it; none at all without one (the stage computes
    # what it did before the knob, to the bit)
    assert programs.program(cfg, stage) == programs.program(
        cfg, dataclasses.replace(stage, shared_warmup=50))
    assert programs.program(cfg, stage).ramped
    assert not programs.program(cfg, dataclasses.replace(stage, shared_warmup=0)).ramped
    assert {"shared_warmup", "head_warmup"} <= set(programs.VALUE_FIELDS["stage"])
    with pytest.raises(JcountError, match="shared_warmup: must be >= 0"):
        dataclasses.replace(cfg, pretraining=(cfg.pretraining[0], dataclasses.replace(
            stage, shared_warmup=-1)))
    # longer than its stage (a shortened protocol's): the ramp never ends
    assert dataclasses.replace(stage, shared_warmup=401).shared_warmup == 401


def test_trigger_value_is_the_trigger_rows_times_it(scene):
    """The triggers on at c equal the triggers at 1 with Hidden 4's two trigger rows
    times c (c = 2: every product and sum the same to the bit but for the rows' own
    doubling, exact), in the plain and the fast path; the other rows see no change."""
    params = _lively(network.init_params(jax.random.key(4), SMALL))
    batch = _batch(key=3)
    seqs = learning.sequences(batch)
    balls = learning.ball_images(scene, batch.layouts)
    h3 = SMALL.hidden3
    scaled = dict(params, hidden4=dict(params["hidden4"],
                                       w=params["hidden4"]["w"].at[h3:].multiply(2.0)))
    at1, at2 = (dataclasses.replace(SMALL, trigger_value=v) for v in (1.0, 2.0))
    for path in ("plain", "local"):
        run = lambda p, net: encoders.unroll(p, net, scene, balls, seqs, encoder=path)
        a, b = run(params, at2), run(scaled, at1)
        np.testing.assert_allclose(a.logits, b.logits, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(a.hand, b.hand)
        assert not np.allclose(a.logits, run(params, at1).logits, atol=1e-3)
    assert network.trigger_input(at1, seqs.targets.trigger) is seqs.targets.trigger
    with pytest.raises(JcountError, match="network.trigger_value: must be > 0"):
        Config(network=dataclasses.replace(SMALL, trigger_value=0.0))
    keys = {Config(network=dataclasses.replace(SMALL, trigger_value=v)).pretraining_key()
            for v in (1.0, 10.0)}
    assert len(keys) == 2
    # at 1.0, the value before the knob, the digests are those of before it
    assert "trigger_value" not in Config(network=at1)._keyed()["network"]


def test_optimizer_names_are_one_registry_that_refuses_the_unknown():
    from jcount.config import checks
    assert tuple(optim.OPTIMIZERS) == checks.OPTIMIZERS
    assert optim.of("adam").per_loss and not optim.of("sgd").per_loss
    assert optim.of("sgd", 0.9).init({"w": jnp.zeros(2)})["velocity"]["w"].shape == (2,)
    with pytest.raises(ValueError, match="unknown optimizer 'rmsprop'; known: sgd, adam"):
        optim.of("rmsprop")
    # Adam's constants are the config's, read where a program is made
    cfg = Config(adam_epsilon=1e-3)
    from jcount import studies
    study = dataclasses.replace(studies.study_config(2, "quick"), adam_epsilon=1e-3)
    assert programs.program(study, study.main).step.adam == (0.9, 0.999, 1e-3) == cfg.adam
    assert "adam_epsilon" not in Config().to_dict()          # the digests of before
    with pytest.raises(JcountError, match="adam_beta2: must be in"):
        Config(adam_beta2=1.0)
    with pytest.raises(JcountError, match="adam_epsilon: must be > 0"):
        Config(adam_epsilon=0.0)
