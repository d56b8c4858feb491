"""The per-seed PyTorch loop a researcher would write, for ``jcount bench``'s comparison.

Same sizes, data and closed gesture loop as jcount's plain path: ``nn.Conv2d``,
``nn.MaxPool2d``, ``nn.Linear`` layers, a Python loop over the 15 steps in which every
sequence's frame (ball image + trigger line + the hand of the posture nearest the last
gesture output) goes through the convolution and Hidden 3, and ``torch.optim.SGD`` on
``eta_num * L_num + eta_gest * L_gest``. Only the bench imports it; torch is the optional
``bench`` extra (``pip install -e '.[bench]'``).
"""
from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np


def _data(n_batches: int, seed: int):
    """Ball images [n, 10, H, W] and the targets of Study 2's six sub-batches, made by
    jcount (so both implementations see the same inputs)."""
    import jax
    import jax.numpy as jnp

    from jcount.engine import learning
    from jcount.scene import layouts, render
    scene = render.make_scene()
    data = layouts.dataset(jax.random.key(seed), n_batches)
    out = []
    for b in range(n_batches):
        batch = learning.Batch(layouts.Layouts(data.columns[b], data.keys[b]),
                               jnp.arange(6, dtype=jnp.int32))
        seqs = learning.sequences(batch)
        out.append({"balls": np.asarray(learning.ball_images(scene, batch.layouts)),
                    "layout": np.asarray(seqs.layout),
                    **{k: np.asarray(v) for k, v in seqs.targets._asdict().items()}})
    banks = {k: np.asarray(v) for k, v in scene._asdict().items()}
    return banks, out


def _loop(iterations: int, threads: int, bf16: bool, seed: int, queue=None):
    import torch
    from torch import nn
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    banks, batches = _data(2, seed)
    t = {k: torch.from_numpy(np.array(v)) for k, v in banks.items()}  # writable copies
    hands, line, postures = t["hands"], t["line"], t["gestures"]

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv = nn.Conv2d(1, 7, 3)
            self.pool = nn.MaxPool2d(2)
            self.hidden3 = nn.Linear(19 * 66 * 7, 130)
            self.hidden4 = nn.Linear(130 + 2, 135)
            self.context = nn.Linear(135, 135, bias=False)
            self.number = nn.Linear(135, 11)
            self.gesture = nn.Linear(135, 7)

        def forward(self, balls, layout, visual, trigger, puppet):
            h = torch.zeros(layout.shape[0], 135)
            seen = torch.full((layout.shape[0],), 11, dtype=torch.long)
            logits, gestures = [], []
            for step in range(15):
                frame = torch.clamp(balls[layout] + visual[:, None, None] * line
                                    + hands[seen] + hands[puppet[:, step]], max=1.0)
                x = self.pool(torch.relu(self.conv(frame[:, None])))
                x = torch.tanh(self.hidden3(x.flatten(1)))
                h = torch.sigmoid(self.hidden4(torch.cat([x, trigger], 1)) + self.context(h))
                g = torch.sigmoid(self.gesture(h))
                logits.append(self.number(h))
                gestures.append(g)
                with torch.no_grad():
                    seen = torch.cdist(g.float(), postures).argmin(1)
            return torch.stack(logits, 1), torch.stack(gestures, 1)

    net = Net()
    opt = torch.optim.SGD(net.parameters(), lr=1.0)
    data = [{k: torch.from_numpy(v) for k, v in b.items()} for b in batches]
    for b in data:
        b["layout"], b["number"], b["gesture"] = (b["layout"].long(), b["number"].long(),
                                                  b["gesture"].long())
        b["puppet_hand"] = b["puppet_hand"].long()

    def iteration(b):
        opt.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits, gest = net(b["balls"], b["layout"], b["visual"], b["trigger"],
                               b["puppet_hand"])
        ce = nn.functional.cross_entropy(logits.float().reshape(-1, 11),
                                         b["number"].reshape(-1), reduction="sum")
        sse = ((gest.float() - postures[b["gesture"]]) ** 2).sum()
        (0.001 * ce + 0.002 * sse).backward()
        opt.step()

    iteration(data[0])  # warm-up
    start = time.perf_counter()
    for i in range(iterations):
        iteration(data[i % len(data)])
    seconds = (time.perf_counter() - start) / iterations
    if queue is not None:
        queue.put(seconds)
    return seconds


def seed_it_per_s(iterations: int = 3, processes: int = 1, threads: int = 1,
                  bf16: bool = False) -> float:
    """Seed-iterations per second of ``processes`` independent per-seed loops (each with
    ``threads`` threads) running at once."""
    if processes == 1:
        return 1.0 / _loop(iterations, threads, bf16, 0)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_loop, args=(iterations, threads, bf16, i, queue))
             for i in range(processes)]
    for p in procs:
        p.start()
    times = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return sum(1.0 / s for s in times)


def available() -> bool:
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True
