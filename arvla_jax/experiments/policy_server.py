"""`arvla eval --policy-server HOST:PORT`: the evaluator's reports with a policy server's policy.

The policy is an `arvla_jax.remote_policy.RemotePolicy` in the place of a trained run's config, so
the one-task rows, the suite tables, their JSON and MP4s are `reports.eval_task` and
`reports.suite_report` unchanged; each JSON also carries the server's address, metadata and the
round-trip timing of its requests ("policy_server"), and the overall timing is printed at the end.
"""

from __future__ import annotations

import contextlib
import logging
from typing import Sequence

import jax

from arvla_jax.experiments import reports
from arvla_jax.remote_policy import RemotePolicy, format_timing
from arvla_jax.runs import TrainedRun

POLICY_NAME = "server"  # the rows' policy column


@contextlib.contextmanager
def _callback_errors_unlogged():
    """JAX logs a failing host callback's traceback before raising; the ArvlaError raised in its
    place says what failed, so the log is held back while the server's policy runs."""
    logger = logging.getLogger("jax._src.callback")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def policy_server_report(address: str, run_dir: str, *, task: str, suites: Sequence[str], backend: str,
                         n_episodes: int, conditions: Sequence[str], perturb_seed: int, batch_worlds: int | None,
                         image_size: int, resize_size: int, replan_steps: int, video_episodes: int) -> list[dict]:
    """The policy served at `address` on `task` (rows per condition) or on every task of `suites`
    (one suite report), worlds rendered at `image_size`; outputs in `run_dir`."""
    remote = RemotePolicy(address, image_size=image_size, resize_size=resize_size, replan_steps=replan_steps)
    print(f"policy server {remote.address}: metadata {remote.metadata}", flush=True)
    fields = lambda: {"policy_server": remote.take_timing()}  # noqa: E731
    try:
        with _callback_errors_unlogged():
            if suites:
                out = [reports.suite_report(
                    run_dir, suites, n_episodes=n_episodes, backend=backend,
                    policy=(remote.fingerprint_params, None, remote, remote.encoder), conditions=conditions,
                    perturb_seed=perturb_seed, batch_worlds=batch_worlds, video_episodes=video_episodes,
                    policy_name=POLICY_NAME, suite_fields=fields)]
            else:
                run = TrainedRun(remote.fingerprint_params, None, {}, remote, {})
                out = reports.eval_task(run, run_dir, task, backend=backend, encoder=remote.encoder,
                                        n_episodes=n_episodes, conditions=conditions, perturb_seed=perturb_seed,
                                        video_episodes=video_episodes, policy_name=POLICY_NAME, row_fields=fields)
    except jax.errors.JaxRuntimeError:
        if remote.error is not None:
            raise remote.error from None
        raise
    finally:
        remote.close()
    print(format_timing(remote.summary()), flush=True)
    return out
