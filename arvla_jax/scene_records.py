"""A suite evaluation's finished scenes on disk, so that an interrupted evaluation resumes.

`arvla_jax.suite_eval.evaluate_suite` writes each scene's rows, with the settings they were
evaluated under, to one JSON file as soon as the scene finishes; a rerun reads back a scene whose
file holds the same settings and refuses one written under other settings (naming the file and
the setting), so that one table never mixes two evaluations. The policy is part of the settings
as a digest of its weights, action statistics and instruction table (`fingerprint`).
"""

from __future__ import annotations

import hashlib
import json
import os

import jax
import numpy as np

from envs.errors import ArvlaError
from envs.fileio import write_json


def scene_path(directory: str, policy_name: str, scene: str) -> str:
    """DIRECTORY/<policy_name>_scene_<scene>.json (a '/' in the scene's name becomes '_')."""
    return os.path.join(directory, f"{policy_name}_scene_{scene.replace('/', '_')}.json")


def fingerprint(*trees) -> str:
    """sha1 of the arrays of `trees` (shapes, dtypes and bytes, in pytree order)."""
    digest = hashlib.sha1()
    for leaf in jax.tree.leaves(jax.device_get(trees)):
        a = np.asarray(leaf)
        digest.update(f"{a.shape}{a.dtype}".encode())
        digest.update(np.ascontiguousarray(a).tobytes())
    return digest.hexdigest()


def read_scene(path: str, settings: dict) -> list[dict] | None:
    """The rows written at `path` under `settings`, or None when there is no file. A file written
    under other settings raises an ArvlaError naming it and the first setting that differs."""
    if not os.path.exists(path):
        return None
    with open(path) as f:
        saved = json.load(f)
    have = saved.get("settings", {})
    for key, want in json.loads(json.dumps(settings)).items():  # tuples compare as the lists JSON holds
        if have.get(key) != want:
            raise ArvlaError(f"{path} holds this scene's results for {key}={have.get(key)!r}, but this run asks "
                             f"for {key}={want!r}: rerun with the file's settings, or move the file away (or pick "
                             "another directory) to evaluate the scene anew")
    return saved["rows"]


def write_scene(path: str, settings: dict, rows: list[dict]) -> None:
    """The scene's `rows` and `settings`, written atomically."""
    write_json(path, {"settings": settings, "rows": rows})
