"""Instruction encoders: the hashing stand-in is deterministic, normalised and word-sensitive."""

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from arvla_jax import language
from envs.errors import ArvlaError

INSTRUCTIONS = [
    "put the black bowl on the plate",
    "pick up the alphabet soup and place it in the basket",
    "turn on the stove",
    "open the top drawer of the cabinet",
]


def test_shape_dtype_norm_and_protocol():
    enc = language.get_encoder("hash")
    assert isinstance(enc, language.InstructionEncoder)
    assert enc.name == "hash" and enc.dim == 384
    emb = enc.encode(INSTRUCTIONS)
    assert emb.shape == (4, 384) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, rtol=1e-6)
    assert language.get_encoder("hash", dim=64).encode(["a b"]).shape == (1, 64)
    empty = enc.encode(["", "!!"])
    np.testing.assert_array_equal(empty, 0.0)
    assert enc.encode([]).shape == (0, 384)


def test_deterministic_within_and_across_processes():
    enc = language.HashingEncoder()
    first = enc.encode(INSTRUCTIONS)
    np.testing.assert_array_equal(first, language.HashingEncoder().encode(INSTRUCTIONS))
    # a fresh interpreter with a different hash seed gives the same bytes
    code = (
        "import sys; from arvla_jax.language import HashingEncoder;"
        f"sys.stdout.buffer.write(HashingEncoder().encode({INSTRUCTIONS!r}).tobytes())"
    )
    repo = pathlib.Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONHASHSEED": "12345", "PYTHONPATH": str(repo)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, check=True, env=env, cwd=repo).stdout
    np.testing.assert_array_equal(np.frombuffer(out, np.float32).reshape(first.shape), first)


def test_case_and_punctuation_insensitive_but_word_sensitive():
    enc = language.HashingEncoder()
    a, b, c = enc.encode(["Put the bowl on the plate.", "put  the BOWL on the plate", "put the plate on the bowl"])
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)  # same words, different order: bigrams tell them apart
    emb = enc.encode(INSTRUCTIONS)
    sims = emb @ emb.T
    assert np.all(sims[~np.eye(4, dtype=bool)] < 0.9)


def test_paraphrases_closer_than_unrelated():
    enc = language.HashingEncoder()
    base, para, other = enc.encode(
        ["put the black bowl on the plate", "place the black bowl onto the plate", "turn on the stove"]
    )
    assert base @ para > base @ other + 0.15
    assert base @ para > 0.3


def test_unknown_encoder_and_bad_inputs_raise():
    with pytest.raises(ArvlaError, match=r"'clip'.*hash"):
        language.get_encoder("clip")
    enc = language.HashingEncoder()
    with pytest.raises(ArvlaError, match="sequence"):
        enc.encode("turn on the stove")
    with pytest.raises(ArvlaError, match="str"):
        enc.encode(["ok", 3])
    with pytest.raises(ArvlaError, match="dim"):
        language.HashingEncoder(dim=0)
