"""The fast paths' hand-written pieces against plain autodiff: convolution + pooling,
the closed loop's backward pass, and the seeds sharded over devices."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcount.config import NetworkConfig
from jcount.engine import data, devices, programs
from jcount.model import network
from jcount.model.encoders import conv, local, loop
from jcount.scene import render


@pytest.mark.parametrize("activation", conv.MONOTONE)
@pytest.mark.parametrize("kernel, pool", [(3, 2), (4, 3)])
def test_conv_pool_equals_lax_conv(activation, kernel, pool):
    net = NetworkConfig(filters=3, kernel=kernel, pool=pool, conv_activation=activation)
    params = network.init_params(jax.random.key(0), net)
    params["conv"]["b"] = jnp.asarray([0.05, -0.02, 0.1])
    images = jnp.clip(jax.random.uniform(jax.random.key(1), (3, 17, 23)) - 0.3, 0.0, 1.0)
    ct = jax.random.normal(jax.random.key(2), network.pooled_features(params, net, images).shape)

    def loss(fn):
        return lambda p: jnp.sum(fn(p, net, images) * ct)
    np.testing.assert_allclose(conv.fast_pooled(params, net, images),
                               network.pooled_features(params, net, images), rtol=1e-6, atol=1e-6)
    g_fast = jax.grad(loss(conv.fast_pooled))(params)["conv"]
    g_ref = jax.grad(loss(network.pooled_features))(params)["conv"]
    for name in ("w", "b"):
        scale = float(jnp.abs(g_ref[name]).max())
        assert scale > 0
        np.testing.assert_allclose(g_fast[name], g_ref[name], rtol=0, atol=1e-5 * scale)


def test_phase_max_takes_the_first_tied_phase_and_keeps_nans():
    """The winning phase is the first on a tie (a constant image ties all four) and a NaN
    pixel makes its cells NaN, as a max would: the variadic reduce is order-free."""
    w = jnp.ones((3, 3, 2))
    x = jnp.ones((1, 8, 10))
    best, arg = conv._phase_max(w, x, 3, 2, 3, 4)
    np.testing.assert_array_equal(best, 9.0)
    np.testing.assert_array_equal(arg, 0)
    ramp = jnp.broadcast_to(jnp.arange(10.0), (1, 8, 10))     # the right column wins
    _, arg = conv._phase_max(w, ramp, 3, 2, 3, 4)
    np.testing.assert_array_equal(arg, 1)
    best, _ = conv._phase_max(w, x.at[0, 4, 5].set(jnp.nan), 3, 2, 3, 4)
    # pixel (4, 5) lies under the taps of pooled rows 1-2 and columns 1-2
    expect = np.zeros((3, 4), bool)
    expect[1:3, 1:3] = True
    np.testing.assert_array_equal(np.isnan(best[0, 0]), expect)


def test_closed_loop_backward_equals_autodiff():
    """The written-out backward pass of the recurrence against JAX's own derivative of
    the same forward scan."""
    kg, kc, ku, kw, kb, kr = jax.random.split(jax.random.key(3), 6)
    batch, width = 5, 6
    c = jax.random.normal(kc, (batch, width))
    U = jax.random.normal(ku, (width, width))
    wg, bg = 3.0 * jax.random.normal(kw, (width, 7)), jax.random.normal(kb, (7,))
    gestures = render.make_scene().gestures
    rows = 24 + len(local.PAIRS)           # one layout's single-hand and pair frames
    G = jax.random.normal(kg, (rows, width))
    row0 = jnp.asarray([0, 12, 0, 12, 12])
    pair0 = jnp.full((batch,), 24)
    puppet = jnp.where(jnp.arange(batch) >= 3, jax.random.randint(kr, (15, batch), 0, 12), 11)
    hands = network.Hands(jnp.asarray([True, True, True, True, False]),
                          jnp.full((15, batch), 11).at[:, 4].set(jnp.arange(15) % 12),
                          puppet)
    ct = jax.random.normal(jax.random.key(4), (15, batch, width))
    args = (wg, bg, gestures, row0, pair0, hands, "sigmoid")

    def fast(G, c, U):
        hs, _ = loop.closed_loop(G, c, U, *args)
        return jnp.sum(hs * ct)

    def plain(G, c, U):
        (hs, _), _ = loop._closed_loop_fwd(G, c, U, *args)
        return jnp.sum(hs * ct)
    own = np.asarray(loop.closed_loop(G, c, U, *args)[1])
    assert len(np.unique(own)) >= 3
    np.testing.assert_array_equal(own[:, 4], np.arange(15) % 12)    # given, not closed
    _, _, used = loop.scan_loop(G, c, U, wg, bg, gestures, row0, pair0, hands,
                                    jax.nn.sigmoid, lambda h, o, r, s: (h, o, r))
    assert (np.asarray(used) >= 24).any(), "some steps must show two hands"
    for a, b in zip(jax.grad(fast, (0, 1, 2))(G, c, U), jax.grad(plain, (0, 1, 2))(G, c, U)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_over_seeds_pads_and_shards():
    """An odd seed count over the devices: each seed's result is its own."""
    xs = {"a": jnp.arange(3.0)[:, None] * jnp.ones((3, 4)), "k": jnp.arange(3)}

    def f(x, shared):
        return x["a"] * shared + x["k"], jnp.sum(x["a"])
    got = jax.jit(lambda xs: devices.over_seeds(f, xs, jnp.float32(2.0)))(xs)
    want = jax.lax.map(lambda x: f(x, 2.0), xs)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("n, batch", [(3, None), (4, None), (5, 2), (4, 8)])
def test_over_seeds_in_place_equals_the_map(n, batch):
    """Each seed's new state and outputs, in place (one at a time) or batched, padded
    over the devices or not, equal a plain map of ``f`` over the seeds, inside a
    jitted program that donates the state."""
    state = {"w": jnp.arange(n * 6.0).reshape(n, 2, 3), "t": jnp.arange(n, dtype=jnp.int32)}
    xs = jnp.linspace(0.5, 1.5, n)

    def f(s, x, shared):
        w = s["w"] * x + shared
        return {"w": w, "t": s["t"] + 1}, (jnp.sum(w), s["t"] * 2)
    want = jax.lax.map(lambda sx: f(sx[0], sx[1], 0.25), (state, xs))
    run = jax.jit(lambda s, x: devices.over_seeds_in_place(f, s, x, jnp.float32(0.25), batch),
                  donate_argnums=0)
    got = run(jax.tree.map(jnp.copy, state), xs)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_array_equal(a, b)


def test_over_seeds_in_place_holds_the_state_once():
    """XLA's own account of the compiled programs (per device): with the state donated,
    the in-place map's temporaries are one seed's, under the state's size, where a
    plain map over the seeds holds another copy of every seed's state."""
    n = 4
    state = devices.place_runs({"w": jnp.ones((n, 256, 1024))})
    xs = devices.place_runs(jnp.ones(n))

    def f(s, x, shared):
        w = jnp.tanh(s["w"] * x + shared)
        return {"w": w}, jnp.sum(w)
    in_place = lambda s, x: devices.over_seeds_in_place(f, s, x, jnp.float32(0.1))
    mapped = lambda s, x: devices.over_seeds(lambda a, sh: f(a[0], a[1], sh), (s, x),
                                             jnp.float32(0.1))
    temp = {name: jax.jit(g, donate_argnums=0).lower(state, xs).compile()
            .memory_analysis().temp_size_in_bytes for name, g in
            (("in place", in_place), ("map", mapped))}
    per_device = state["w"].nbytes // min(len(jax.devices()), n)
    assert temp["in place"] < per_device <= temp["map"], temp


def test_make_runs_writes_its_outputs_where_place_runs_puts_them():
    """A fresh state made by ``make_runs`` holds ``f``'s values, laid out as
    ``place_runs`` lays out the same arrays (so a chunk's first call does not compile
    for another layout), for a run count the devices divide and one they do not."""
    for n in (4, 3):
        tree = {"w": np.arange(n * 6, dtype=np.float32).reshape(n, 2, 3)}
        rows = np.array([0, 0, 1, 1, 2, 3][:n]) % n
        made = devices.make_runs(lambda t, r: jax.tree.map(lambda a: a[r] * 2, t),
                                 tree, rows)
        np.testing.assert_array_equal(made["w"], tree["w"][rows] * 2)
        placed = devices.place_runs({"w": jnp.asarray(tree["w"])})
        assert made["w"].sharding.is_equivalent_to(placed["w"].sharding, 3), n


def test_release_freed_memory_calls_glibc_and_says_so_elsewhere(monkeypatch):
    """True where the C library is glibc (it has ``malloc_trim``), False where no
    such call is found, and then nothing is called."""
    import ctypes
    import platform as host
    from jcount import platform
    platform._malloc_trim.cache_clear()
    assert platform.release_freed_memory() == (host.libc_ver()[0] == "glibc")

    def no_libc(*a, **k):
        raise OSError("no such library")
    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    platform._malloc_trim.cache_clear()
    try:
        assert platform.release_freed_memory() is False
    finally:
        monkeypatch.undo()
        platform._malloc_trim.cache_clear()


def test_a_chunk_takes_its_inputs_state():
    """A training chunk is given the runs' networks and optimizer states (donated): the
    arrays passed in are deleted by the call, so a chunk holds one copy of them."""
    from jcount import studies
    cfg = dataclasses.replace(studies.study_config(2, "quick"), eval_every=1)
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, hidden3=8,
                                                               hidden4=6))
    keys = data.seed_keys([0, 1])
    params = devices.place_runs(data.init_params(cfg, keys))     # as a run places them
    opt = devices.place_runs(programs.init_opt_state(cfg, params))
    chunk = programs.make_chunk(programs.program(cfg, cfg.main))
    out = chunk(params, opt, programs.run_values(cfg, cfg.main, 2), render.scene_of(cfg),
                data.training_sets(cfg, keys), keys.schedule, jnp.int32(0))
    jax.block_until_ready(out)
    assert all(a.is_deleted() for a in jax.tree.leaves((params, opt)))
    assert not any(a.is_deleted() for a in jax.tree.leaves(out[:2]))


def test_materialize_is_the_identity():
    """Values (a NaN first element included) and gradients pass through unchanged."""
    x = jnp.arange(12.0).reshape(3, 4)
    tree = {"a": x, "b": jnp.arange(5, dtype=jnp.int8)}
    for a, b in zip(jax.tree.leaves(jax.jit(conv.materialize)(tree)), jax.tree.leaves(tree)):
        np.testing.assert_array_equal(a, b)
    nan = x.at[0, 0].set(jnp.nan)
    np.testing.assert_array_equal(jax.jit(conv.materialize)(nan), nan)
    g = jax.grad(lambda x: jnp.sum(jnp.sin(conv.materialize(x))))(x)
    np.testing.assert_allclose(g, jnp.cos(x), rtol=1e-6)


def test_times_transposed_is_a_times_w_transposed():
    """``a @ w.T`` in the layout the backward pass uses, eager and jitted, against the
    float64 product within float32's bound for a sum of 5 products."""
    a = jax.random.normal(jax.random.key(3), (3, 5))
    w = jax.random.normal(jax.random.key(4), (7, 5))
    exact = np.asarray(a, np.float64) @ np.asarray(w, np.float64).T
    bound = 5 * np.finfo(np.float32).eps * (np.abs(np.asarray(a, np.float64))
                                            @ np.abs(np.asarray(w, np.float64)).T)
    for f in (local.times_transposed, jax.jit(local.times_transposed)):
        got = np.asarray(f(a, w))
        assert got.shape == (3, 7)
        assert np.all(np.abs(got - exact) <= bound)


def test_local_hidden3_backward_equals_autodiff(monkeypatch):
    """The written-out backward pass of Hidden 3's plain and window parts against JAX's
    own derivative of the same forward, with two groups, overlapping boxes (the in-place
    accumulations must add, not overwrite) and a box smaller than its window."""
    grid, filters, h3, n = (5, 9), 2, 4, 3
    ks = jax.random.split(jax.random.key(8), 5)
    pooled = jax.random.normal(ks[0], (n, filters, *grid))
    cells = (jax.random.normal(ks[1], (n, filters, 3, 3, 4)),      # 3 windows of 3 x 4
             jax.random.normal(ks[2], (n, filters, 2, 1, 2)))      # 1 window of 2 x 2
    # per window: its box (r0, r1, c0, c1) and where the box starts inside the window
    boxes = (((1, 4, 0, 4, 0, 0), (2, 4, 4, 7, 0, 1), (1, 4, 5, 9, 0, 0)),
             ((0, 2, 4, 6, 0, 0),))
    w3 = jax.random.normal(ks[3], (filters * grid[0] * grid[1], h3))
    b3 = jax.random.normal(ks[4], (h3,))
    cts = jax.random.normal(jax.random.key(9), (n, h3)), (
        jax.random.normal(jax.random.key(10), (n, 3, h3)),
        jax.random.normal(jax.random.key(11), (n, 1, h3)))

    def loss(f):
        def g(pooled, cells, w3, b3):
            base, outs = f(pooled, cells, w3, b3)
            return jnp.sum(base * cts[0]) + sum(jnp.sum(o * c) for o, c in zip(outs, cts[1]))
        return g
    fast = loss(lambda *a: local.local_hidden3(*a, boxes, grid))
    plain = loss(lambda *a: local._local_hidden3_fwd(*a, boxes, grid)[0])
    args = (pooled, cells, w3, b3)
    grads = jax.grad(plain, (0, 1, 2, 3))(*args)
    for a, b in zip(jax.tree.leaves(jax.grad(fast, (0, 1, 2, 3))(*args)),
                    jax.tree.leaves(grads)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    # the evaluation's many layouts materialize the boxes' differences first: same values
    direct = local.local_hidden3(*args, boxes, grid)
    monkeypatch.setattr(local, "MATERIALIZE_DIFFS_FROM", 1)
    for a, b in zip(jax.tree.leaves(local.local_hidden3(*args, boxes, grid)),
                    jax.tree.leaves(direct)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(jax.grad(fast, (0, 1, 2, 3))(*args)),
                    jax.tree.leaves(grads)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_test_sets_rendered_once_equal_rendered_each_time():
    """A run's pre-rendered test images (sharded over the devices, an odd run count) are
    its own, and evaluating from them gives what rendering inside the evaluation gives."""
    from jcount import studies
    from jcount.engine import evaluation
    cfg = studies.study_config(2, "quick")
    keys = data.seed_keys([3, 4, 5])
    tests = data.test_sets(cfg, keys, 0)["all"]
    scene = render.make_scene()
    images = programs.render_tests()(scene, tests)
    params = data.init_params(cfg, keys)
    for r in range(3):
        test = jax.tree.map(lambda a, r=r: a[r], tests)
        np.testing.assert_array_equal(images[r], jax.jit(evaluation.render_test)(scene, test))
    got = programs.make_evaluate(cfg)(params, scene, tests, images, jnp.ones(3, bool),
                                 programs.net_values(cfg, 3))
    p = jax.tree.map(lambda a: a[1], params)
    want = jax.jit(lambda p, t: evaluation.evaluate(p, cfg.network, scene, t))(
        p, jax.tree.map(lambda a: a[1], tests))
    np.testing.assert_array_equal(got[1], want)


def test_threefry_unrolled_gives_jax_default_bits():
    """jcount lowers threefry unrolled on CPU; the bits are those of JAX's own (rolled)
    lowering, computed in a process without jcount."""
    import subprocess
    import sys
    code = ("import jax, numpy as np; k = jax.random.key(7); "
            "print(np.asarray(jax.jit(lambda k: jax.random.bits(k, (64,)))(k)).tolist())")
    theirs = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout
    ours = np.asarray(jax.jit(lambda k: jax.random.bits(k, (64,)))(jax.random.key(7)))
    assert ours.tolist() == eval(theirs)


def test_evaluation_program_takes_the_runs_encoder(monkeypatch):
    """The host's evaluation program (``make_evaluate``) evaluates with the encoder the
    run trains with: its "plain" program (``network.unroll``) gives the accuracies the
    default "local" one gives, on a network lively enough that they are not all 0 or 1;
    an unknown encoder is refused before anything compiles."""
    import helpers
    cfg = helpers.tiny(study=2)
    keys = data.seed_keys([3, 4])
    tests = data.test_sets(cfg, keys, 0)["all"]
    scene = render.make_scene()
    images = programs.render_tests()(scene, tests)
    params = jax.vmap(helpers.lively)(data.init_params(cfg, keys))
    args = (params, scene, tests, images, jnp.ones(2, bool), programs.net_values(cfg, 2))
    from jcount.engine import evaluation
    seen, correct = [], evaluation.batch_correct
    monkeypatch.setattr(evaluation, "batch_correct", lambda *a, encoder="local", **k: (
        seen.append(encoder), correct(*a, encoder=encoder, **k))[1])
    local_acc = np.asarray(programs.make_evaluate(cfg)(*args))
    plain_acc = np.asarray(programs.make_evaluate(cfg, encoder="plain")(*args))
    assert "plain" in seen             # traced through the plain path, not the local one
    np.testing.assert_array_equal(plain_acc, local_acc)
    assert 0.0 < np.nanmean(local_acc) < 1.0 and len(np.unique(local_acc)) > 5
    with pytest.raises(ValueError, match="unknown encoder 'fast'"):
        programs.make_evaluate(cfg, encoder="fast")
