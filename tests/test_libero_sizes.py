"""The project's objects against LIBERO's sizes (envs/libero/tasks/libero_object_sizes.json).

Each object listed in MATCHED is built alone and the bounding box of all its geoms (visual and
collision, yaw 0) is compared per axis with the bounding box of LIBERO's collision geoms, within
TOL_M. The objects not listed keep the project's own sizes: the flat stove and wine rack (other
shapes than LIBERO's), the cabinets and microwave (within 6 mm of LIBERO's per axis), the mugs,
moka pot, basket, frying pan and caddy, and the remaining grocery items (LIBERO's XML frames of
the cans, cartons and lying bottles are turned at placement by its object classes, which the
facts do not hold).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from envs.errors import ArvlaError
from envs.libero import object_sizes
from envs.libero import objects as objects_lib

TOL_M = 0.004   # per axis: LIBERO's scanned meshes are round, the project's primitives square or octagonal
MATCHED = ("akita_black_bowl", "plate", "cookies", "glazed_rim_porcelain_ramekin", "cream_cheese",
           "butter", "bbq_sauce", "black_book", "wine_bottle")


def _extent(type_name: str) -> np.ndarray:
    spec = mujoco.MjSpec()
    objects_lib.add_object(spec, spec.worldbody, f"{type_name}_1")
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in range(m.ngeom):
        rot = d.geom_xmat[g].reshape(3, 3)
        size = m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            half = np.abs(rot) @ size
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            half = np.abs(rot) @ np.array([size[0], size[0], size[1]])
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_ELLIPSOID:   # bounded by its axes' box
            half = np.abs(rot) @ size
        else:
            raise AssertionError(f"geom type {m.geom_type[g]} of {type_name}")
        lo, hi = np.minimum(lo, d.geom_xpos[g] - half), np.maximum(hi, d.geom_xpos[g] + half)
    return hi - lo


@pytest.mark.parametrize("type_name", MATCHED)
def test_object_extent_matches_libero(type_name):
    ours = _extent(type_name)
    theirs = np.array(object_sizes.collision_size(type_name))
    assert np.all(np.abs(ours - theirs) <= TOL_M), f"{type_name}: project {ours.round(4)}, LIBERO {theirs}"


def test_sizes_facts_values():
    # spot values of the committed facts (benchmarks/libero_object_sizes.py)
    np.testing.assert_allclose(object_sizes.collision_size("akita_black_bowl"), (0.1072, 0.10701, 0.05054))
    np.testing.assert_allclose(object_sizes.collision_size("plate"), (0.13762, 0.13747, 0.01895))
    np.testing.assert_allclose(object_sizes.collision_size("cookies"), (0.06208, 0.08262, 0.0188))
    assert object_sizes.horizontal_radius("akita_black_bowl") == pytest.approx(0.03536)
    with pytest.raises(ArvlaError, match="no_such_thing"):
        object_sizes.collision_size("no_such_thing")
