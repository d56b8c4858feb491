"""The per-seed PyTorch loop a careful researcher would write, for ``jcount bench``'s
comparison: the same algorithm as the config's training, on the same data.

``nn.Conv2d``, ``nn.MaxPool2d`` and ``nn.Linear`` layers, fp32. With teacher forcing
(``feedback = "teacher"``, the calibrated default) every step's frame (ball image +
trigger line + the hand of the last step's *target* posture + the puppet's hand) is known
before the loop: they are composed at once, go through the convolution and Hidden 3 in
batches (``STEPS_PER_ENCODE``), and Hidden 4's input weights take all 15 steps in one
matmul, so only the Elman recurrence loops; with the closed loop (the uncalibrated
values) each step's frame waits for the last step's gesture output. The
update is the config's: one ``torch.optim.Adam`` per loss (Keras' constants, each loss's
gradient from its own backward pass through the shared graph, each optimizer at its
loss's rate; torch's batched backward of both, ``is_grads_batched``, was slower here),
or ``torch.optim.SGD`` on ``eta_num * L_num + eta_gest * L_gest``.

Adam's epsilon: torch adds it to the bias-corrected sqrt(v / (1 - b2^t)), Keras (and
jcount, ``engine.optim``) to sqrt(v); the two agree at step t where torch's epsilon is
Keras' over sqrt(1 - b2^t). The timed loop uses Keras' 1e-7 (the cost is the same);
``check`` uses step 1's equivalent, so its one update is the same update.

Only the bench imports this; torch is the optional ``bench`` extra
(``pip install -e '.[bench]'``).
"""
from __future__ import annotations

import math
import multiprocessing as mp
import time

import numpy as np


# With teacher forcing every frame is known before the loop; the convolution and Hidden 3
# take them STEPS_PER_ENCODE steps (all sequences) at a time. All 15 at once (900 frames,
# a 128 MB conv activation) ran at half the rate of one step at a time here (2 cores:
# 0.29-0.30 against 0.58-0.70 seed-it/s, one thread, a busy machine): the activations
# and their gradients stop fitting the caches.
STEPS_PER_ENCODE = 1


def _data(cfg, n_batches: int, seed: int):
    """jcount's scene banks and ``n_batches`` training batches of the config's main
    training (all its skills, one sub-batch each), as numpy: each batch's ball images
    [10, H, W], the sequences' layouts, targets and the teacher-forced own hands
    [B, 15] (so both implementations see the same inputs)."""
    import jax
    import jax.numpy as jnp

    from jcount.engine import learning
    from jcount.model import network
    from jcount.scene.skills import SKILLS
    from jcount.scene import layouts, render
    scene = render.scene_of(cfg)
    data = layouts.dataset(jax.random.key(seed), n_batches)
    skills = jnp.asarray([SKILLS.index(s) for s in cfg.main.skills], jnp.int32)

    @jax.jit
    def make(columns, keys):
        batch = learning.Batch(layouts.Layouts(columns, keys), skills)
        seqs = learning.sequences(batch)
        hands = network.hands_of(seqs.targets, cfg.feedback)
        return batch, {"balls": learning.ball_images(scene, batch.layouts),
                       "layout": seqs.layout, "given": hands.given.T,
                       **seqs.targets._asdict()}
    out = []
    for b in range(n_batches):
        batch, arrays = make(data.columns[b], data.keys[b])
        out.append({k: np.asarray(v) for k, v in arrays.items()})
    banks = {k: np.asarray(v) for k, v in scene._asdict().items()}
    return banks, out, batch


def _torch_model(cfg, banks):
    """(the network as an ``nn.Module``, the training iteration, its two losses'
    function) for ``cfg``."""
    import torch
    from torch import nn

    from jcount.model.network import N_JOINTS, N_TRIGGERS, N_WORDS
    net = cfg.network
    t = {k: torch.from_numpy(np.array(v)) for k, v in banks.items()}  # writable copies
    hands, line, postures = t["hands"], t["line"], t["gestures"]
    h, w = hands.shape[1:]
    flat = net.flat_size()

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv = nn.Conv2d(1, net.filters, net.kernel)
            self.pool = nn.MaxPool2d(net.pool)
            self.hidden3 = nn.Linear(flat, net.hidden3)
            self.hidden4 = nn.Linear(net.hidden3 + N_TRIGGERS, net.hidden4)
            self.context = nn.Linear(net.hidden4, net.hidden4, bias=False)
            self.number = nn.Linear(net.hidden4, N_WORDS)
            self.gesture = nn.Linear(net.hidden4, N_JOINTS)
            nn.init.constant_(self.conv.bias, net.conv_bias_init)

        def encode(self, frames):                    # [N, H, W] -> Hidden 3 [N, hidden3]
            x = self.pool(torch.relu(self.conv(frames[:, None])))
            return torch.tanh(self.hidden3(x.flatten(1)))

        def elman(self, x4, hid):                    # one step from Hidden 4's input
            hid = torch.sigmoid(x4 + self.context(hid))
            return hid, self.number(hid), torch.sigmoid(self.gesture(hid))

        def forward(self, b):
            n = b["layout"].shape[0]
            hid = torch.zeros(n, net.hidden4)
            base = b["balls"][b["layout"]] + b["visual"][:, None, None] * line
            trig = b["trigger"] * net.trigger_value
            logits, gestures = [], []
            if cfg.feedback == "teacher":             # every frame known before the loop
                frames = torch.clamp(base[:, None] + hands[b["given"]]
                                     + hands[b["puppet_hand"]], max=1.0)
                h3 = torch.cat([self.encode(f.reshape(-1, h, w)).reshape(n, f.shape[1], -1)
                                for f in frames.split(STEPS_PER_ENCODE, 1)], 1)
                x4 = self.hidden4(torch.cat([h3, trig[:, None].expand(n, 15, -1)], 2))
                for step in range(15):
                    hid, lo, g = self.elman(x4[:, step], hid)
                    logits.append(lo)
                    gestures.append(g)
            else:                                     # each frame waits for the last
                seen = torch.full((n,), hands.shape[0] - 1, dtype=torch.long)
                for step in range(15):
                    frame = torch.clamp(base + hands[seen] + hands[b["puppet_hand"][:, step]],
                                        max=1.0)
                    x4 = self.hidden4(torch.cat([self.encode(frame), trig], 1))
                    hid, lo, g = self.elman(x4, hid)
                    logits.append(lo)
                    gestures.append(g)
                    with torch.no_grad():
                        seen = torch.cdist(g, postures).argmin(1)
            return torch.stack(logits, 1), torch.stack(gestures, 1)

    def losses(model, b):
        logits, gest = model(b)
        ce = nn.functional.cross_entropy(logits.reshape(-1, N_WORDS), b["number"].reshape(-1),
                                         reduction="sum")
        sse = ((gest - postures[b["gesture"]]) ** 2).sum()
        if cfg.reduction == "mean":
            ce, sse = ce / logits.shape[0], sse / logits.shape[0]
        return ce, sse
    return Net, losses


def _etas(cfg):
    from jcount.engine.programs import stage_etas
    return stage_etas(cfg, cfg.main)


def _optimizers(cfg, model, eps: float | None = None, fused: bool = False):
    """The config's update as torch optimizers: [(optimizer, which loss)], ``None`` for
    the rates' weighted sum (SGD)."""
    import torch

    eps = cfg.adam_epsilon if eps is None else eps
    eta_num, eta_gest = _etas(cfg)
    if cfg.optimizer == "adam":
        make = lambda lr: torch.optim.Adam(model.parameters(), lr=lr, betas=cfg.adam[:2],
                                           eps=eps, fused=fused)
        return [(make(eta_num), 0), (make(eta_gest), 1)]
    if cfg.optimizer == "sgd":
        return [(torch.optim.SGD(model.parameters(), lr=1.0, momentum=cfg.momentum), None)]
    raise ValueError(f"the PyTorch loop has no optimizer {cfg.optimizer!r} (sgd, adam)")


def _step(cfg, model, losses, opts, b):
    """One update; the two losses."""
    import torch
    ce, sse = losses(model, b)
    params = list(model.parameters())
    if opts[0][1] is None:                           # SGD on the weighted sum
        eta_num, eta_gest = _etas(cfg)
        opts[0][0].zero_grad()
        (eta_num * ce + eta_gest * sse).backward()
        opts[0][0].step()
        return ce, sse
    grads = (torch.autograd.grad(ce, params, retain_graph=True, allow_unused=True),
             torch.autograd.grad(sse, params, allow_unused=True))
    for opt, which in opts:                          # both from the same parameters
        for p, g in zip(params, grads[which]):
            p.grad = g
        opt.step()
    return ce, sse


def _tensors(batches):
    import torch
    data = []
    for b in batches:
        d = {k: torch.from_numpy(np.array(v)) for k, v in b.items()}
        for k in ("layout", "number", "gesture", "puppet_hand", "given"):
            d[k] = d[k].long()
        data.append(d)
    return data


def _loop(cfg, iterations: int, threads: int, seed: int, fused: bool, queue=None):
    import torch
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    banks, batches, _ = _data(cfg, 2, seed)
    Net, losses = _torch_model(cfg, banks)
    model = Net()
    opts = _optimizers(cfg, model, fused=fused)
    data = _tensors(batches)
    _step(cfg, model, losses, opts, data[0])          # warm-up
    start = time.perf_counter()
    for i in range(iterations):
        _step(cfg, model, losses, opts, data[i % len(data)])
    seconds = (time.perf_counter() - start) / iterations
    if queue is not None:
        queue.put(seconds)
    return seconds


def seed_it_per_s(cfg, iterations: int = 3, processes: int = 1, threads: int = 1,
                  fused: bool = False) -> float:
    """Seed-iterations per second of ``processes`` independent per-seed loops (each with
    ``threads`` threads) running at once; ``fused``: torch's fused Adam."""
    if processes == 1:
        return 1.0 / _loop(cfg, iterations, threads, 0, fused)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_loop, args=(cfg, iterations, threads, i, fused, queue))
             for i in range(processes)]
    for p in procs:
        p.start()
    times = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return sum(1.0 / s for s in times)


# torch's state-dict key <- (jcount's layer, leaf, the axes' order in torch's layout)
_LAYOUT = {"conv.weight": ("conv", "w", (3, 2, 0, 1)), "conv.bias": ("conv", "b", None),
           "hidden3.weight": ("hidden3", "w", (1, 0)), "hidden3.bias": ("hidden3", "b", None),
           "hidden4.weight": ("hidden4", "w", (1, 0)), "hidden4.bias": ("hidden4", "b", None),
           "context.weight": ("hidden4", "u", (1, 0)),
           "number.weight": ("number", "w", (1, 0)), "number.bias": ("number", "b", None),
           "gesture.weight": ("gesture", "w", (1, 0)), "gesture.bias": ("gesture", "b", None)}


def to_torch(model, params) -> None:
    """Load jcount's parameters (one run's pytree) into the torch ``model``."""
    import torch
    sd = {}
    for key, (layer, leaf, axes) in _LAYOUT.items():
        a = np.asarray(params[layer][leaf])
        sd[key] = torch.from_numpy(np.array(a if axes is None else a.transpose(axes)))
    model.load_state_dict(sd)


def from_torch(model) -> dict:
    """The torch ``model``'s parameters as jcount's pytree (numpy)."""
    sd = model.state_dict()
    out = {}
    for key, (layer, leaf, axes) in _LAYOUT.items():
        a = sd[key].detach().numpy()
        out.setdefault(layer, {})[leaf] = a if axes is None else a.transpose(np.argsort(axes))
    return out


def check(cfg, seed: int = 0, encoder: str = "local") -> dict:
    """The torch loop against jcount's training step from the same parameters, on the
    same batch: each loss's relative difference, and the largest difference of one
    update's step per layer relative to that layer's largest step (jcount's
    ``train_step``, ``encoder``'s path)."""
    import jax
    import jax.numpy as jnp
    import torch

    from jcount.engine import data as run_data, learning, programs
    from jcount.scene import render
    torch.set_num_threads(1)
    banks, batches, batch = _data(cfg, 1, seed)
    params = jax.tree.map(lambda a: a[0], run_data.init_params(cfg, run_data.seed_keys([seed])))
    Net, losses = _torch_model(cfg, banks)
    model = Net()
    to_torch(model, params)
    _, beta2, epsilon = cfg.adam
    eps = epsilon / math.sqrt(1 - beta2)              # Keras' epsilon at step 1 (above)
    ce, sse = _step(cfg, model, losses, _optimizers(cfg, model, eps=eps),
                    _tensors(batches)[0])
    after = from_torch(model)

    scene = render.scene_of(cfg)
    step = programs.program(cfg, cfg.main, encoder=encoder).step
    # (jcount's step renders the batch's ball images from its layouts' keys, as _data did)
    train_step = jax.jit(learning.train_step, static_argnums=(2, 6))
    new, _, ls = train_step(params, learning.init_opt_state(params, step), cfg.network,
                            scene, batch, jnp.asarray(_etas(cfg), jnp.float32), step)
    rel = lambda a, b: abs(float(a) - float(b)) / max(abs(float(b)), 1e-30)
    steps = {}
    for layer in params:
        for leaf in params[layer]:
            ours = np.asarray(params[layer][leaf]) - np.asarray(new[layer][leaf])
            theirs = np.asarray(params[layer][leaf]) - after[layer][leaf]
            steps[f"{layer}.{leaf}"] = float(np.abs(ours - theirs).max()
                                             / max(np.abs(ours).max(), 1e-30))
    return {"number_loss": rel(ce.item(), ls.number),
            "gesture_loss": rel(sse.item(), ls.gesture), "step": steps}


# The layers jcount's update moves, and the bounds within which the torch loop's update
# must equal it on the small network ``verify`` checks (Adam's first step is about
# eta * sign(g), so a gradient's rounding near 0 moves its entry of the step by up to
# about eta * |dg| / epsilon: 1e-3 of the layer's largest step bounds that there).
LAYERS = {"conv.w", "conv.b", "hidden3.w", "hidden3.b", "hidden4.w", "hidden4.u",
          "hidden4.b", "number.w", "number.b", "gesture.w", "gesture.b"}
LOSS_BOUND, STEP_BOUND = 1e-5, 1e-3


def disagreements(r: dict) -> list[str]:
    """What in ``check``'s result ``r`` is outside the bounds (empty: the torch loop
    makes jcount's update)."""
    out = [f"{k} differs by {r[k]:.2g} (relative; bound {LOSS_BOUND:g})"
           for k in ("number_loss", "gesture_loss") if not r[k] < LOSS_BOUND]
    if set(r["step"]) != LAYERS:
        out.append(f"the layers stepped are {sorted(r['step'])}, not {sorted(LAYERS)}")
    out += [f"{k}'s step differs by {v:.2g} of its largest (bound {STEP_BOUND:g})"
            for k, v in sorted(r["step"].items()) if not v < STEP_BOUND]
    return out


def verify(cfg) -> None:
    """Refuse to time a torch loop that does not make jcount's update: ``check`` of
    ``cfg``'s study on a small network (filters 2, Hidden 3 12, Hidden 4 10) through the
    plain path, within the bounds above. ``jcount bench`` calls it before timing the
    loop, wherever torch is installed."""
    import dataclasses

    from jcount import JcountError
    from jcount.config import NetworkConfig
    small = dataclasses.replace(cfg, network=NetworkConfig(filters=2, hidden3=12, hidden4=10))
    wrong = disagreements(check(small, encoder="plain"))
    if wrong:
        raise JcountError("the PyTorch loop does not make jcount's update: "
                          + "; ".join(wrong))


def available() -> bool:
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True
