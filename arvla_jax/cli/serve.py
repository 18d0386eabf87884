"""`arvla serve`: a trained run's policy over openpi's websocket policy protocol (arvla_jax.serve)."""

from __future__ import annotations

from arvla_jax.openpi_protocol import format_address
from arvla_jax.runs import load_run
from arvla_jax.serve import ServedPolicy, make_server


def cmd_serve(args) -> None:
    """Serves RUN_DIR's policy on HOST:PORT until interrupted; prints one line once it listens."""
    run = load_run(args.run_dir)
    policy = ServedPolicy(run)
    policy.warm_up()
    cfg = run.policy_cfg
    with make_server(policy, args.host, args.port) as server:
        print(f"serving {args.run_dir} on ws://{format_address(args.host, args.port)}: {cfg.head} head, "
              f"{cfg.n_frames}-frame window, chunks of {cfg.action_horizon} action(s), {cfg.image_size} px images; "
              "openpi's LIBERO observation layout; Ctrl-C stops", flush=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
