"""The spectral bank as a value: the projection onto demonstrated action patterns that
`arvla_jax.spectral.build_bank` computes, the operators that apply it, and its .npz file format.

A bank is an orthonormal basis B [T * d, k] of a subspace of flattened trajectories; `project`
maps tau [..., T, d] to B B^T vec(tau), `residual` is what lies outside, and `coefficients` are
the k coordinates (the paper's Pi_k*). Files are written atomically and checked on reading
(format, version, shapes, orthonormality).
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from envs.errors import ArvlaError
from envs.fileio import atomic_write

BANK_FORMAT = "arvla-spectral-bank"
BANK_VERSION = 1
_INT_FIELDS = ("k_star", "k_variance", "k_gap", "k", "T", "d", "radius")



class SpectralBank(NamedTuple):
    """The precomputed projection. Sizes are read from array shapes in `project`, so a bank can be
    passed through jit as an argument (its int fields then trace as scalars)."""

    basis: jax.Array  # float32 [T * d, k], orthonormal columns spanning the demonstrated patterns
    mean: jax.Array  # float32 [T, d], mean of the resampled demos used
    eigvals: jax.Array  # float32 [n], Laplacian eigenvalues of the demos used, ascending
    indices: jax.Array  # int32 [n], which of the given demos were used
    sigma: jax.Array  # float32 [], kernel bandwidth (median DTW distance)
    k_star: int  # components chosen by the dual criterion
    k_variance: int  # the variance criterion's k
    k_gap: int  # the eigen-gap criterion's k
    k: int  # basis columns: rank of the eigen-trajectories (+ mean), <= k_star + 1
    T: int  # frames per trajectory (resample length)
    d: int  # action size per frame
    radius: int  # DTW band radius used



def _flat(bank: SpectralBank, tau):
    tau = jnp.asarray(tau)
    size = bank.basis.shape[0]
    if tau.ndim < 2 or tau.shape[-2] * tau.shape[-1] != size:
        raise ArvlaError(
            f"trajectory shape {tuple(tau.shape)} does not match the bank: need [..., T, d] with T * d = {size}"
        )
    return tau, jnp.reshape(tau, tau.shape[:-2] + (size,))


def coefficients(bank: SpectralBank, tau):
    """The paper's Pi_k*: R^(T x d) -> R^k, coordinates of vec(tau [..., T, d]) in the basis -> [..., k]."""
    _, v = _flat(bank, tau)
    return jnp.matmul(v, bank.basis, precision=lax.Precision.HIGHEST)


def project(bank: SpectralBank, tau):
    """Orthogonal projection of tau [..., T, d] onto the bank's subspace, B B^T vec(tau) -> [..., T, d]."""
    tau, v = _flat(bank, tau)
    coeff = jnp.matmul(v, bank.basis, precision=lax.Precision.HIGHEST)
    return jnp.reshape(jnp.matmul(coeff, bank.basis.T, precision=lax.Precision.HIGHEST), tau.shape)


def residual(bank: SpectralBank, tau):
    """tau - project(bank, tau), the part outside the demonstrated patterns -> [..., T, d];
    eq. (4)'s consistency loss is its squared norm."""
    return jnp.asarray(tau) - project(bank, tau)

# ----------------------------------------------------------------------------- files


_INT_FIELDS = ("k_star", "k_variance", "k_gap", "k", "T", "d", "radius")


def save_bank(path: str | os.PathLike, bank: SpectralBank) -> None:
    """Write the bank to an .npz file atomically (a reader never sees a half-written file)."""
    arrays = {name: np.asarray(getattr(bank, name)) for name in ("basis", "mean", "eigvals", "indices", "sigma")}
    arrays.update({name: np.int64(getattr(bank, name)) for name in _INT_FIELDS})
    arrays["format"] = np.array(json.dumps({"format": BANK_FORMAT, "version": BANK_VERSION}))
    with atomic_write(path, suffix=".tmp.npz") as tmp:
        np.savez(tmp, **arrays)


def load_bank(path: str | os.PathLike, T: int | None = None, d: int | None = None) -> SpectralBank:
    """Read a bank written by `save_bank`; ArvlaError if the file is missing, corrupt, of another
    format or version, internally inconsistent, or not for trajectories of T frames of size d."""
    path = Path(path)
    if not path.is_file():
        raise ArvlaError(f"spectral bank file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            fields = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise ArvlaError(f"spectral bank file {str(path)!r} is not a readable .npz file ({err})") from None
    needed = ("format", "basis", "mean", "eigvals", "indices", "sigma") + _INT_FIELDS
    missing = [name for name in needed if name not in fields]
    if missing:
        raise ArvlaError(f"spectral bank file {str(path)!r} lacks {', '.join(missing)}")
    try:
        header = json.loads(str(fields["format"]))
    except ValueError:
        header = {}
    if header != {"format": BANK_FORMAT, "version": BANK_VERSION}:
        raise ArvlaError(
            f"spectral bank file {str(path)!r} has header {header!r}; "
            f"expected format {BANK_FORMAT!r} version {BANK_VERSION}"
        )
    ints = {name: int(fields[name]) for name in _INT_FIELDS}
    basis = np.asarray(fields["basis"], np.float64)
    if basis.shape != (ints["T"] * ints["d"], ints["k"]) or fields["mean"].shape != (ints["T"], ints["d"]):
        raise ArvlaError(
            f"spectral bank file {str(path)!r} is inconsistent: basis {basis.shape}, mean "
            f"{fields['mean'].shape} for T={ints['T']}, d={ints['d']}, k={ints['k']}"
        )
    gram_err = float(np.max(np.abs(basis.T @ basis - np.eye(ints["k"])))) if np.all(np.isfinite(basis)) else np.inf
    if gram_err > 1e-4:
        raise ArvlaError(
            f"spectral bank file {str(path)!r}: basis columns are not orthonormal (max |B^T B - I| = {gram_err:.3g})"
        )
    for name, want in (("T", T), ("d", d)):
        if want is not None and ints[name] != want:
            raise ArvlaError(
                f"spectral bank file {str(path)!r} is for {name}={ints[name]}, but {name}={want} was asked for"
            )
    return SpectralBank(
        basis=jnp.asarray(fields["basis"], jnp.float32),
        mean=jnp.asarray(fields["mean"], jnp.float32),
        eigvals=jnp.asarray(fields["eigvals"], jnp.float32),
        indices=jnp.asarray(fields["indices"], jnp.int32),
        sigma=jnp.asarray(fields["sigma"], jnp.float32),
        **ints,
    )
