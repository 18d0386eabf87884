"""How ARVLAT merges the vision-language feature with the proprio encoding (paper §4.2, §5).

    gated  (the paper's):  g = sigmoid(W_g [F_vl; E_p]),  F = g * W_v F_vl + (1 - g) * W_p' E_p
    concat (the paper's "old model" baseline, fusion by concatenation):  F = W_c [F_vl; E_p] + b_c

Both map `F_vl [B, K, d]` and `E_p [B, K, Dp]` to `F [B, K, d]`; the parameters live in the
policy's dict under the names below (the gated ones as they always were).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from arvla_jax import nn

# fusion name -> what it computes
FUSIONS = {
    "gated": "learnable sigmoid gate between W_v F_vl and W_p' E_p (paper §4.2)",
    "concat": "one linear layer over the concatenation [F_vl; E_p] (the single-pass baseline)",
}


def init(keys: tuple, fusion: str, d: int, proprio_hidden: int) -> dict:
    """Fusion parameters; `keys` = (gate key, vision-projection key, proprio-projection key)."""
    k_gate, k_wv, k_wp = keys
    if fusion == "concat":
        return {"fuse_concat": nn.linear_init(k_gate, d + proprio_hidden, d)}  # W_c
    return {
        "gate": nn.linear_init(k_gate, d + proprio_hidden, d),  # W_g
        "gate_vision": nn.linear_init(k_wv, d, d, bias=False),  # W_v
        "gate_proprio": nn.linear_init(k_wp, proprio_hidden, d, bias=False),  # W_p'
    }


def apply(params: dict, fusion: str, f_vl: jax.Array, e_p: jax.Array) -> jax.Array:
    """`F [B, K, d]` from `f_vl [B, K, d]` and `e_p [B, K, Dp]`."""
    both = jnp.concatenate([f_vl, e_p], axis=-1)  # [B, K, d + Dp]
    if fusion == "concat":
        return nn.linear(params["fuse_concat"], both)
    gate = jax.nn.sigmoid(nn.linear(params["gate"], both))  # [B, K, d]
    return gate * nn.linear(params["gate_vision"], f_vl) + (1 - gate) * nn.linear(params["gate_proprio"], e_p)
