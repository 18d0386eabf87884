"""Property-based fuzzing (hypothesis) of what users hand the project: demo files and flags.

Every property states what must come out of random, often hostile, input: a clear error (an
`envs.errors.ArvlaError`, or argparse's exit 2, naming what was wrong) or a correct result:
  * the HDF5 reader (`arvla_jax.demos`): a corrupted shard (truncated, bytes flipped, emptied, a
    dataset deleted, reshaped, retyped or given a NaN, an attribute deleted) reads as the original,
    or as the documented fallback, or raises an ArvlaError that names the file (and the demo and
    the key where one is to blame), never a raw h5py / NumPy / OS error;
  * every count, integer-list and float flag of every `arvla` command, found from the parser.
The profile is derandomized, so CI sees the same examples on every run. No JAX is needed here.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import math

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from arvla_jax import cli, demos
from arvla_jax.cli import checks, flags
from envs.errors import ArvlaError

settings.register_profile("arvla-fuzz", max_examples=15, deadline=None, derandomize=True, database=None,
                          print_blob=False, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
FUZZ = settings.get_profile("arvla-fuzz")
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


# ================================================================================================
# HDF5 reader: random corruptions of one valid shard

DEMO_T = (3, 2)  # steps of the shard's two demos
IMG = 4  # camera frames IMG x IMG
FLOAT_KEYS = ("actions", "rewards", "obs/ee_pos", "obs/ee_ori", "obs/gripper_states", "obs/joint_states")
DEMO_KEYS = tuple(demos._DEMO_KEYS)
# Attributes the reader falls back on when they are missing (LIBERO's own files), and the fallback.
ATTR_FALLBACKS = {
    ("data", "problem_info"): lambda want: dataclasses.replace(want, problem_info={}),
    ("data", "env_args"): lambda want: dataclasses.replace(want, env_args={}),
    ("data", "instruction"): lambda want: want,  # problem_info's language_instruction
    ("data", "total"): lambda want: want,  # not read
    ("data", "arvla_format_version"): lambda want: dataclasses.replace(want, format_version=None),
}


def _demo_attr_fallback(demo: int, name: str):
    def fallback(want):
        if name == "num_samples":  # a check only
            return want
        episodes = list(want.episodes)  # "success": any(dones)
        episodes[demo] = dataclasses.replace(episodes[demo], success=bool(episodes[demo].dones.any()))
        return dataclasses.replace(want, episodes=episodes)
    return fallback


def _episode(rng: np.random.Generator, n: int, success: bool) -> demos.Episode:
    quat = rng.normal(size=(n, 4)).astype(np.float32)
    dones = np.zeros(n, np.uint8)
    dones[-1] = success
    return demos.Episode(
        actions=rng.uniform(-1, 1, (n, 7)).astype(np.float32),
        agentview_rgb=rng.integers(0, 256, (n, IMG, IMG, 3), dtype=np.uint8),
        eye_in_hand_rgb=rng.integers(0, 256, (n, IMG, IMG, 3), dtype=np.uint8),
        ee_pos=rng.normal(size=(n, 3)).astype(np.float32), ee_ori=quat / np.linalg.norm(quat, axis=-1, keepdims=True),
        gripper_states=rng.uniform(0, 0.04, (n, 2)).astype(np.float32),
        joint_states=rng.normal(size=(n, 7)).astype(np.float32), rewards=dones.astype(np.float32), dones=dones,
        success=success)


class Shard:
    """A valid two-demo shard: its path, its bytes, what read_demos returns for it, and where the
    corrupted copies go (a short repr: hypothesis prints it with every failing example)."""

    def __init__(self, path, blob: bytes, want: demos.DemoFile, bad):
        self.path, self.blob, self.want, self.bad = path, blob, want, bad
        self.regions = [(0, len(blob))] + _data_regions(path, blob)  # (start, length): where flips land

    def __iter__(self):
        return iter((self.path, self.blob, self.want, self.bad))

    def __repr__(self) -> str:
        return f"Shard({str(self.path)!r})"


def _data_regions(path, blob: bytes) -> list[tuple[int, int]]:
    """(start, length) in the file of every dataset's bytes (a contiguous array, or the first chunk
    of a chunked one) and of the string attributes, so that flips also land on what is read."""
    regions = []
    with h5py.File(path, "r") as f:
        for i in range(len(DEMO_T)):
            for key in DEMO_KEYS:
                dset = f[f"data/demo_{i}/{key}"]
                if dset.chunks is None:
                    regions.append((dset.id.get_offset(), dset.id.get_storage_size()))
                else:
                    chunk = dset.id.get_chunk_info(0)
                    regions.append((chunk.byte_offset, chunk.size))
        for name in ("instruction", "problem_info", "env_args"):
            text = f["data"].attrs[name].encode()
            regions.append((blob.index(text), len(text)))
    return regions


@pytest.fixture(scope="module")
def shard(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz_demos")
    rng = np.random.default_rng(0)
    path = demos.write_demos(folder / "valid.hdf5", [_episode(rng, n, n == 3) for n in DEMO_T],
                             instruction="put the bowl on the plate", env_args={"env_name": "libero", "hz": 20},
                             problem_name="libero_tabletop_manipulation")
    return Shard(path, path.read_bytes(), demos.read_demos(path), folder / "corrupt.hdf5")


def _assert_same(got: demos.DemoFile, want: demos.DemoFile) -> None:
    assert (got.instruction, got.env_args, got.problem_info, got.format_version) == (
        want.instruction, want.env_args, want.problem_info, want.format_version)
    assert len(got.episodes) == len(want.episodes)
    for a, b in zip(got.episodes, want.episodes):
        for field in dataclasses.fields(demos.Episode):
            x, y = getattr(a, field.name), getattr(b, field.name)
            if isinstance(y, np.ndarray):
                assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), field.name
            else:
                assert x == y, field.name


def _read(path):
    """(DemoFile, None) or (None, the ArvlaError's message); any other exception propagates."""
    try:
        return demos.read_demos(path), None
    except ArvlaError as err:
        return None, str(err)


def _read_info(path):
    try:
        return demos.read_demo_info(path), None
    except ArvlaError as err:
        return None, str(err)


BYTE_CORRUPTIONS = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0, exclude_max=True)),  # keep this fraction of the bytes
    st.tuples(st.just("flip"), st.integers(0, 10**6), st.floats(0.0, 1.0, exclude_max=True),
              st.lists(st.integers(1, 255), min_size=1, max_size=16)),  # xor bytes from a fraction of a region on
    st.tuples(st.just("empty")))


@FUZZ
@given(corruption=BYTE_CORRUPTIONS)
def test_demo_reader_byte_corruption_reads_the_original_or_names_the_file(shard, corruption):
    path, blob, want, bad = shard
    kind, *args = corruption
    if kind == "truncate":
        data = blob[:int(args[0] * len(blob))]
    elif kind == "flip":
        region_start, region_length = shard.regions[args[0] % len(shard.regions)]
        start = region_start + int(args[1] * region_length)
        data = bytearray(blob)
        for i, x in enumerate(args[2][:len(blob) - start]):
            data[start + i] ^= x
        data = bytes(data)
    else:
        data = b""
    bad.write_bytes(data)
    got, message = _read(bad)
    if message is None:
        _assert_same(got, want)
    else:
        assert str(bad) in message, message
    info, info_message = _read_info(bad)
    assert info is not None or str(bad) in info_message, info_message
    if got is not None:  # what the data says, the metadata says too
        assert (info.n_episodes, info.lengths, info.image_shape) == (2, list(DEMO_T), (IMG, IMG))


def _reshaped(arr: np.ndarray, how: str) -> np.ndarray:
    if how == "drop_step":
        return arr[:-1]
    if how == "add_step":
        return np.concatenate([arr, arr[-1:]])
    if how == "add_axis":
        return arr[..., None]
    if how == "drop_axis":
        return arr[..., 0] if arr.ndim > 1 else arr[0]
    return np.concatenate([arr, arr[..., -1:]], axis=-1) if arr.ndim > 1 else arr[:, None]  # "widen"


DATASET_CORRUPTIONS = st.one_of(
    st.tuples(st.just("delete"), st.sampled_from(DEMO_KEYS)),
    st.tuples(st.just("reshape"), st.sampled_from(DEMO_KEYS),
              st.sampled_from(["drop_step", "add_step", "add_axis", "drop_axis", "widen"])),
    st.tuples(st.just("retype"), st.sampled_from(DEMO_KEYS), st.sampled_from(["S8", "complex64", "float64", "int16"])),
    st.tuples(st.just("non_finite"), st.sampled_from(FLOAT_KEYS), st.floats(0.0, 1.0, exclude_max=True),
              NON_FINITE),
    st.tuples(st.just("group"), st.sampled_from(DEMO_KEYS)))  # a group where the dataset was


@FUZZ
@given(demo=st.integers(0, len(DEMO_T) - 1), corruption=DATASET_CORRUPTIONS)
def test_demo_reader_bad_dataset_names_the_file_demo_and_key(shard, demo, corruption):
    path, blob, want, bad = shard
    kind, key, *args = corruption
    bad.write_bytes(blob)
    name = f"data/demo_{demo}/{key}"
    image = demos._DEMO_KEYS[key] is None
    with h5py.File(bad, "a") as f:
        arr = f[name][()]
        del f[name]
        if kind == "reshape":
            f[name] = _reshaped(arr, args[0])
        elif kind == "retype":
            f[name] = arr.astype("S8") if args[0] == "S8" else arr.astype(args[0])
        elif kind == "non_finite":
            arr = arr.copy()
            arr.reshape(-1)[int(args[0] * arr.size)] = args[1]
            f[name] = arr
        elif kind == "group":
            f.create_group(name)
    got, message = _read(bad)
    # float64 holds float32 values exactly, and int16 the 0 / 1 of rewards and dones: the same data
    harmless = kind == "retype" and (args[0] == "float64" and not image
                                     or args[0] == "int16" and key in ("rewards", "dones"))
    if harmless:
        assert message is None, message
        _assert_same(got, want)
        return
    assert message is not None, f"{kind} {name} {args} was read without an error"
    assert str(bad) in message and f"data/demo_{demo}" in message, message
    # the key is named, except where a changed shape shows as the other demo's mismatch or the
    # first demo's width
    assert f"'{key}'" in message or "'actions'" in message, message
    info, info_message = _read_info(bad)
    assert info is not None or str(bad) in info_message, info_message


@FUZZ
@given(where=st.sampled_from(["data", *(f"data/demo_{i}" for i in range(len(DEMO_T)))]), pick=st.integers(0, 100),
       strip_crc=st.booleans())
def test_demo_reader_missing_attribute_is_refused_or_gives_the_documented_fallback(shard, where, pick, strip_crc):
    """With its CRC-32s a shard that lost an attribute is corrupt (losing a CRC only loses the
    check); without them (LIBERO's own files) the reader falls back as documented."""
    path, blob, want, bad = shard
    bad.write_bytes(blob)
    with h5py.File(bad, "a") as f:
        if strip_crc:
            for group in ("data", *(f"data/demo_{i}" for i in range(len(DEMO_T)))):
                del f[group].attrs["arvla_crc32"]
        names = sorted(f[where].attrs)
        attr = names[pick % len(names)]
        del f[where].attrs[attr]
    got, message = _read(bad)
    if attr == "arvla_crc32":
        expected = want
    elif not strip_crc:
        assert message is not None and str(bad) in message and "CRC-32" in message, message
        assert where == "data" or where in message, message
        return
    elif where == "data":
        expected = ATTR_FALLBACKS[(where, attr)](want)
    else:
        expected = _demo_attr_fallback(int(where.rsplit("_", 1)[1]), attr)(want)
    assert message is None, message
    _assert_same(got, expected)


# ================================================================================================
# command line: every count and float flag of every command

def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _is_float_type(parse) -> bool:
    """A float flag: its type reads "0.5" as a float (float, flags.std, ...) or is a list of fractions."""
    if parse is checks.fraction_list:
        return True
    try:
        return callable(parse) and isinstance(parse("0.5"), float)
    except (argparse.ArgumentTypeError, TypeError, ValueError):
        return False


def _flags_of(kind: str) -> list[tuple[str, str, object, str]]:
    """(command, flag, type, dest) of every option whose argparse type is of `kind`: "count" (flags.count),
    "int_list" (checks.int_list) or "float" (a float, flags.std, checks.fraction_list)."""
    found = []
    for command, parser in _commands().items():
        for action in parser._actions:
            kind_of = getattr(action.type, "__qualname__", "").split(".")[0]
            if (kind == "float" and _is_float_type(action.type)) or kind_of == kind:
                found.append((command, action.option_strings[-1], action.type, action.dest))
    return found


COUNT_FLAGS = _flags_of("count")
INT_LIST_FLAGS = _flags_of("int_list")
FLOAT_FLAGS = _flags_of("float")


def test_the_flag_tables_are_enumerated_from_the_parser():
    counts = {(c, f): t for c, f, t, _ in COUNT_FLAGS}
    assert len(counts) >= 20 and counts[("eval", "--episodes")] is flags.POSITIVE
    assert counts[("so101-collect", "--batch")] is flags.POSITIVE and counts[("eval", "--video")] is flags.NON_NEGATIVE
    assert {c for c, _ in counts} >= {"collect", "train", "eval", "demo", "bench", "so101-collect"}
    floats = {(c, f): t for c, f, t, _ in FLOAT_FLAGS}
    assert floats[("collect", "--expert-noise")] is flags.std and floats[("so101-collect", "--noise")] is flags.std
    assert floats[("pretrain-scale", "--fractions")] is checks.fraction_list
    assert ("bench", "--worlds") in {(c, f) for c, f, _, _ in INT_LIST_FLAGS}


def _minimum(parse) -> int:
    return inspect.getclosurevars(parse).nonlocals["minimum"]


def _parse(command: str, flag: str, dest: str, text: str, capsys):
    """(value, None) if the command line parses, else (None, argparse's message); exit code 2."""
    try:
        args = cli.build_parser().parse_args([command, f"{flag}={text}"])
    except SystemExit as err:
        assert err.code == 2
        return None, capsys.readouterr().err
    return getattr(args, dest), None


NUMBER_TEXT = st.one_of(
    st.integers(-10**30, 10**30).map(str), st.integers(-3, 3).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr), st.sampled_from(["nan", "inf", "-inf", "NaN", "1e3",
                                                                                  "0x10", "", " ", "five", "1,2"]),
    st.text(max_size=8))


@FUZZ
@given(pick=st.integers(0, 10**6), text=NUMBER_TEXT)
def test_count_flags_take_counts_and_refuse_the_rest_naming_the_flag(capsys, pick, text):
    command, flag, parse, dest = COUNT_FLAGS[pick % len(COUNT_FLAGS)]
    minimum = _minimum(parse)
    value, message = _parse(command, flag, dest, text, capsys)
    try:
        number = int(text)
    except ValueError:
        number = None
    if number is not None and number >= minimum:
        assert value == number and type(value) is int
    else:
        assert message is not None, f"{command} {flag}={text!r} gave {value!r}"
        assert f"argument {flag}: expected an integer >= {minimum}, got {text!r}" in message, message


@FUZZ
@given(pick=st.integers(0, 10**6), n=st.integers(-10**20, 10**20))
def test_count_flags_parse_every_integer_at_its_range(capsys, pick, n):
    command, flag, parse, dest = COUNT_FLAGS[pick % len(COUNT_FLAGS)]
    minimum = _minimum(parse)
    value, message = _parse(command, flag, dest, str(n), capsys)
    if n >= minimum:
        assert value == n and message is None
    else:
        assert value is None and f"argument {flag}: expected an integer >= {minimum}, got '{n}'" in message


@FUZZ
@given(pick=st.integers(0, 10**6), items=st.lists(st.one_of(st.integers(-5, 10**12).map(str), NUMBER_TEXT),
                                                   min_size=1, max_size=4))
def test_int_list_flags_take_comma_lists_of_counts(capsys, pick, items):
    command, flag, parse, dest = INT_LIST_FLAGS[pick % len(INT_LIST_FLAGS)]
    minimum, text = _minimum(parse), ",".join(items)
    assume("=" not in text)
    value, message = _parse(command, flag, dest, text, capsys)
    parts = [p.strip() for p in text.split(",") if p.strip()]

    def ok(p):
        try:
            return int(p) >= minimum
        except ValueError:
            return False
    if parts and all(ok(p) for p in parts):
        assert value == text
    else:
        assert message is not None and f"argument {flag}: expected a comma list of integers >= {minimum}" in message


FLOAT_TEXT = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                       st.floats(-2.0, 2.0).map(str), st.integers(-5, 5).map(str),
                       st.sampled_from(["nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-0.0", "", "x"]))


@pytest.mark.parametrize("command,flag,parse,dest", FLOAT_FLAGS, ids=[f"{c} {f}" for c, f, _, _ in FLOAT_FLAGS])
@pytest.mark.parametrize("text", ["nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999", "-1e999"])
def test_every_float_flag_refuses_non_finite_values_naming_the_flag(capsys, command, flag, parse, dest, text):
    """Each float flag is a noise level, a probability or a fraction: "nan" and "inf" mean nothing."""
    value, message = _parse(command, flag, dest, text, capsys)
    assert message is not None, f"{command} {flag}={text} gave {value!r}"
    assert f"argument {flag}: expected " in message, message


@FUZZ
@given(pick=st.integers(0, 10**6), text=FLOAT_TEXT)
def test_noise_and_fraction_flags_take_exactly_their_range(capsys, pick, text):
    """flags.std: a finite number >= 0; flags.fraction: one in [0, 1]; checks.fraction_list: a
    comma list of those (the text is kept)."""
    ranged = [f for f in FLOAT_FLAGS if f[2] in (flags.std, flags.fraction, checks.fraction_list)]
    command, flag, parse, dest = ranged[pick % len(ranged)]
    value, message = _parse(command, flag, dest, text, capsys)
    try:
        number = float(text)
    except ValueError:
        number = None
    if parse is checks.fraction_list:
        valid, want = number is not None and 0.0 <= number <= 1.0, "expected a comma list of numbers in [0, 1]"
    elif parse is flags.fraction:
        valid, want = number is not None and 0.0 <= number <= 1.0, "expected a number in [0, 1]"
    else:
        valid, want = number is not None and math.isfinite(number) and number >= 0, "expected a finite number >= 0"
    if valid:
        assert message is None and (value == text if parse is checks.fraction_list else value == number)
    else:
        assert message is not None, f"{command} {flag}={text!r} gave {value!r}"
        assert f"argument {flag}: {want}" in message, message


