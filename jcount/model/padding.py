"""Padded widths (sweeps, architecture.md "Sweeps"): a network of Hidden 3 / Hidden 4 widths
held in the arrays of a wider one, so that grid points of several widths share one
program."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jcount.config import NetworkConfig
from jcount.model.network import N_JOINTS, N_TRIGGERS, N_WORDS, Params


# Padded widths (sweeps): a network of Hidden 3 / Hidden 4 widths (h3, h4) held in the
# arrays of a wider one, so that grid points of several widths share one program. The
# extra units' weights in and out are zero and stay zero (their gradients are masked in
# the update, ``learning.sgd_step``): an extra unit then adds exact zeros to every unit
# it feeds, and the padded network computes the narrow one's function (equal up to the
# order of a matmul's sums).

def pad_params(params: Params, wide: NetworkConfig) -> Params:
    """The narrow ``params`` placed into zero arrays of ``wide``'s shapes (no seed
    axis). Hidden 4's input rows are [Hidden 3 units, triggers]; the triggers' rows move
    to the end of the wide Hidden 3."""
    h3, h4 = params["hidden3"]["b"].shape[0], params["hidden4"]["b"].shape[0]
    H3, H4 = wide.hidden3, wide.hidden4
    if h3 > H3 or h4 > H4:
        raise ValueError(f"widths ({h3}, {h4}) exceed the padded ({H3}, {H4})")

    def into(a, shape):
        return jnp.zeros(shape, a.dtype).at[tuple(slice(0, n) for n in a.shape)].set(a)

    w4 = params["hidden4"]["w"]
    w4_wide = (jnp.zeros((H3 + N_TRIGGERS, H4), w4.dtype)
               .at[:h3, :h4].set(w4[:h3]).at[H3:, :h4].set(w4[h3:]))
    return {
        "conv": params["conv"],
        "hidden3": {"w": into(params["hidden3"]["w"], (wide.flat_size(), H3)),
                    "b": into(params["hidden3"]["b"], (H3,))},
        "hidden4": {"w": w4_wide,
                    "u": into(params["hidden4"]["u"], (H4, H4)),
                    "b": into(params["hidden4"]["b"], (H4,))},
        "number": {"w": into(params["number"]["w"], (H4, N_WORDS)),
                   "b": params["number"]["b"]},
        "gesture": {"w": into(params["gesture"]["w"], (H4, N_JOINTS)),
                    "b": params["gesture"]["b"]},
    }


def unpad_params(params: Params, narrow: NetworkConfig) -> Params:
    """The inverse of ``pad_params``."""
    h3, h4 = narrow.hidden3, narrow.hidden4
    w4 = params["hidden4"]["w"]
    return {
        "conv": params["conv"],
        "hidden3": {"w": params["hidden3"]["w"][:, :h3], "b": params["hidden3"]["b"][:h3]},
        "hidden4": {"w": jnp.concatenate([w4[:h3, :h4], w4[-N_TRIGGERS:, :h4]]),
                    "u": params["hidden4"]["u"][:h4, :h4], "b": params["hidden4"]["b"][:h4]},
        "number": {"w": params["number"]["w"][:h4], "b": params["number"]["b"]},
        "gesture": {"w": params["gesture"]["w"][:h4], "b": params["gesture"]["b"]},
    }


def width_mask(wide: NetworkConfig, widths: jax.Array) -> dict:
    """1 on the weights of a padded network that belong to the narrow one of ``widths``
    = (h3, h4) (traced), 0 on the padding: {layer: {leaf: mask}} for the padded layers."""
    H3, H4 = wide.hidden3, wide.hidden4
    on3 = jnp.arange(H3) < widths[0]                                       # [H3]
    on4 = jnp.arange(H4) < widths[1]                                       # [H4]
    rows4 = jnp.concatenate([on3, jnp.ones((N_TRIGGERS,), bool)])         # [H3 + 2]
    f = lambda m: m.astype(jnp.float32)
    return {
        "hidden3": {"w": f(jnp.broadcast_to(on3, (wide.flat_size(), H3))), "b": f(on3)},
        "hidden4": {"w": f(rows4[:, None] & on4[None]), "u": f(on4[:, None] & on4[None]),
                    "b": f(on4)},
        "number": {"w": f(jnp.broadcast_to(on4[:, None], (H4, N_WORDS)))},
        "gesture": {"w": f(jnp.broadcast_to(on4[:, None], (H4, N_JOINTS)))},
    }
