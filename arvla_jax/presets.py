"""Named size presets: one bundle of env, policy and training sizes per name (`--preset`).

`tiny` fits a 2-core CPU in minutes; `default` is the GPU configuration. Command-line flags
override single fields; `policy_config` and `lora_config` turn a preset into the library's
config dataclasses, so the CLI and the benchmarks build the same configurations. The training
configs (`train_config`, `spin_config`) are built beside the training stages in
`arvla_jax.experiments.pipeline`: this module stays cheap to import (the CLI's parser reads the
preset names for its help), and the trainer pulls in the checkpoint and data libraries.
"""

from __future__ import annotations

import dataclasses

from arvla_jax.lora import LoRAConfig
from arvla_jax.policy import ARVLATConfig
from envs.errors import lookup


@dataclasses.dataclass(frozen=True)
class Preset:
    image_size: int  # camera images (square)
    n_demos: int  # expert demonstrations to collect
    collect_batch: int  # worlds per collection sweep
    policy: str  # "tiny" or "default" ARVLATConfig
    train: str  # "tiny" or "default" TrainConfig
    train_steps: int  # optimizer steps
    eval_episodes: int  # LIBERO: 50
    video_episodes: int  # episodes written to the MP4
    recipe: str = "bc"  # what `arvla demo` trains: "bc" on the demos, or "dagger" rounds after BC on them (RECIPES)
    dagger_rounds: int = 4  # recipe "dagger": policy-driven rounds after the BC steps
    dagger_worlds: int = 16  # worlds rolled out per round
    dagger_round_steps: int = 500  # optimizer steps per round
    dagger_horizon: int = 150  # control steps per round rollout (the expert needs about 70 on libero_spatial/0)
    dagger_takeover: float = 1.0  # the expert's gate (DaggerConfig.takeover): ungated rounds collapsed there
    dagger_takeover_steps: int = 10  # steps per takeover
    demo_action_horizon: int = 1  # actions per predicted chunk in `arvla demo` (1: the paper's single-step policy)
    demo_chunk_exec: str = "receding"  # how the demo's chunks are executed (policy.CHUNK_EXEC)


RECIPES = {
    "bc": "behaviour cloning on the expert demos (executed-motion noise, clean labels)",
    "dagger": "behaviour cloning on the demos, then DAgger rounds: the policy drives, the expert takes over where "
              "it strays and labels the steps it drove, the demos stay in the dataset",
}


PRESETS = {
    # Fits a 2-core CPU in minutes: small images, few demos, a short training run.
    # The demo predicts 8-action chunks with ACT's temporal ensembling: on libero_spatial/0 (one
    # seed each, 2-core CPU) 74 % without and 88 % with the proprio quaternion's fixed hemisphere,
    # against 20-52 % over five runs of single-step BC (benchmarks/RESULTS.md, "Action chunks").
    "tiny": Preset(image_size=64, n_demos=50, collect_batch=50, policy="tiny", train="tiny",
                   train_steps=2500, eval_episodes=50, video_episodes=4, demo_action_horizon=8,
                   demo_chunk_exec="ensemble"),
    # The GPU configuration: 50 demos, >= 10k steps.
    "default": Preset(image_size=128, n_demos=50, collect_batch=50, policy="default", train="default",
                      train_steps=10_000, eval_episodes=50, video_episodes=6),
}

# Executed-motion noise while collecting. One task (the demo): 0.05. Whole suites: 0.02, because
# 0.05 breaks LIBERO-Object's grasps of the small grocery items (measured with MuJoCo C on 16
# states each of libero_object/0, /7, /9: 0, 0 and 2 successes at 0.05; 15, 16, 15 at 0.02).
TASK_EXPERT_NOISE = 0.05
SUITE_EXPERT_NOISE = 0.02


def get_preset(name: str) -> Preset:
    """The preset called `name`; an unknown name raises ArvlaError listing the valid ones."""
    return lookup(PRESETS, name, "preset")


def policy_config(size: str, image_size: int, **overrides) -> ARVLATConfig:
    """The presets' ARVLAT configuration: `size` is "tiny" or "default"; `overrides` set other
    fields (e.g. the action chunk's `action_horizon`, `chunk_exec`, `chunk_steps`)."""
    cfg = ARVLATConfig.tiny() if size == "tiny" else ARVLATConfig()
    # Spatial-softmax pooling keeps where things are in the image, which a pick-and-place policy
    # needs; global average pooling throws it away.
    return dataclasses.replace(cfg, image_size=image_size, vision_pool="spatial_softmax", **overrides)


def lora_config(preset: Preset) -> LoRAConfig:
    return LoRAConfig.tiny() if preset.policy == "tiny" else LoRAConfig()
