"""LIBERO's object sizes as facts read from its scene assets (tasks/libero_object_sizes.json).

The JSON is written by benchmarks/libero_object_sizes.py from LIBERO's assets; this module only
reads it. Sizes are the axis-aligned bounding box of each category's collision geoms in the
object's own frame (yaw 0), in m; `horizontal_radius` is the radius LIBERO's placement sampler
keeps objects apart by.
"""

from __future__ import annotations

import functools
import json
import os

from envs.errors import ArvlaError, lookup

SIZES_PATH = os.path.join(os.path.dirname(__file__), "tasks", "libero_object_sizes.json")


@functools.lru_cache(maxsize=None)
def all_sizes() -> dict:
    """{category: {"collision": {"size_m", "min_m", "max_m"}, "visual", "horizontal_radius_m", "sites"}}."""
    with open(SIZES_PATH) as f:
        return json.load(f)["objects"]


def collision_size(category: str) -> tuple[float, float, float]:
    """(x, y, z) extent, m, of LIBERO's collision geoms of `category`."""
    return tuple(lookup(all_sizes(), category, "LIBERO object category")["collision"]["size_m"])


def horizontal_radius(category: str) -> float:
    """LIBERO's horizontal radius of `category` (its placement sampler's clearance), m."""
    r = lookup(all_sizes(), category, "LIBERO object category")["horizontal_radius_m"]
    if r is None:
        raise ArvlaError(f"LIBERO category {category!r} has no horizontal_radius_site")
    return float(r)
