"""What every robot's env shares: the observation layout.

Observation layout of the LIBERO env (robosuite's names): `ee_pos` [3], `ee_ori` [4] (x, y, z, w),
`gripper_states` [2] (finger joint positions), `joint_states` [7], `proprio` [8] =
`proprio_from_obs(ee_pos, ee_ori, gripper_states)`, and `<camera>_rgb` uint8 [H, W, 3] per camera.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

def proprio_from_obs(ee_pos, ee_ori, gripper_states):
    """The proprio vector [..., 8]: ee_pos 3, ee_ori quaternion (x, y, z, w) 4, gripper width 1.

    The width is |q_left| + |q_right|: our Franka's fingers both range 0..0.04 m, robosuite's
    range 0..0.04 and -0.04..0, and this is the opening in either convention. Works on NumPy and
    JAX arrays (and under jit); returns the same kind of array as its inputs, in float32.
    """
    xp = jnp if any(isinstance(a, jax.Array) for a in (ee_pos, ee_ori, gripper_states)) else np
    width = xp.sum(xp.abs(gripper_states), axis=-1, keepdims=True)
    parts = [xp.asarray(ee_pos, dtype=xp.float32), xp.asarray(ee_ori, dtype=xp.float32), width.astype(xp.float32)]
    return xp.concatenate(parts, axis=-1)

