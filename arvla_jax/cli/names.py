"""The names `arvla` checks its flags against before it imports JAX or MuJoCo.

The registries themselves (tasks, suites, perturbations, presets, ...) live in modules that import
JAX, MuJoCo or the policy at their top, which costs seconds; a mistyped name should be refused in
well under that. So the command line keeps plain copies of the names here, and
`tests/test_cli.py::test_light_names_match_the_registries` checks each copy against its registry,
so the two cannot drift apart.
"""

from __future__ import annotations

# envs.libero.scenes.SUITES, in LIBERO's order; each suite has tasks <suite>/0 .. <suite>/9
# (envs.libero.tasks.TASKS).
LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
TASKS_PER_SUITE = 10
LIBERO_TASKS = tuple(f"{suite}/{i}" for suite in LIBERO_SUITES for i in range(TASKS_PER_SUITE))

# arvla_jax.presets.PRESETS and the collection noise defaults beside it.
PRESETS = ("tiny", "default")
TASK_EXPERT_NOISE = 0.05
SUITE_EXPERT_NOISE = 0.02

# arvla_jax.cli.studies.PRETRAIN_SCALE_PRESETS (pretrain_scale.PretrainScaleConfig and its tiny()).
PRETRAIN_SCALE_PRESETS = ("default", "tiny")

# envs.physics.BACKENDS; "auto" is the command line's: MuJoCo C on a CPU, MJX on an accelerator.
PHYSICS_BACKENDS = ("c", "mjx")
BACKENDS = ("auto", *PHYSICS_BACKENDS)

# envs.perturb.PERTURBATIONS, and those of kind "render" (a visual shift, what `adapt` adapts to).
PERTURBATIONS = ("none", "light", "color", "camera", "distractor", "paraphrase")
RENDER_PERTURBATIONS = ("none", "light", "color", "camera")

# arvla_jax.language.ENCODERS.
ENCODERS = ("hash", "minilm")

# arvla_jax.experiments.ablation.ABLATION_ROWS (their keys).
ABLATION_ROWS = ("full", "no_infonce", "no_consist", "no_temporal", "no_reg")

# What arvla_jax.experiments.bench.main runs for each `--what` item; policy sizes of bench.
BENCH_ITEMS = ("physics", "render", "rollout", "train", "spin_train", "suite_eval")
POLICY_SIZES = ("tiny", "default")

# envs.so101.tasks.HETERO_TASKS: the 15 HeteroMotion tasks (TABLE2_TASKS), then the 3 downstream ones.
SO101_TABLE2_TASKS = (
    "cond_sides", "cond_bin_or_box", "cond_bowl",
    "marker_between_blocks", "blocks_in_line", "block_right_of_marker",
    "slide_block_right", "push_block_to_region", "push_block_to_box",
    "bin_all_but_red", "bin_all_but_block", "bin_non_blue",
    "give_block_to_human", "take_block_from_human", "give_cracker_to_human",
)
SO101_DOWNSTREAM_TASKS = ("pick_place_cup", "stack_blocks", "sort_blocks")
SO101_TASKS = SO101_TABLE2_TASKS + SO101_DOWNSTREAM_TASKS
# arvla_jax.experiments.so101_collect.TASK_SETS: what `so101-collect --tasks` takes besides names.
SO101_TASK_SETS = ("all", "table2", "downstream")
# arvla_jax.policy.CHUNK_EXEC: how a policy predicting action chunks executes them.
CHUNK_EXECS = ("receding", "ensemble")
# arvla_jax.policy.ACTION_SPACES: how a LIBERO policy predicts rotation.
ACTION_SPACES = ("axis_angle", "rot6d")
# arvla_jax.dagger.LABELS: where the labelling expert's memory comes from.
DAGGER_LABELS = ("rebuilt", "carried")
# arvla_jax.dagger.MIXING: how often beta's coin is drawn.
DAGGER_MIXING = ("step", "episode")
# arvla_jax.dagger.ACTION_BOUNDS: the normalised actions' bounds in a DAgger run.
DAGGER_ACTION_BOUNDS = ("symmetric", "percentile")
# arvla_jax.presets.RECIPES: what `arvla demo` trains.
DEMO_RECIPES = ("bc", "dagger")
# arvla_jax.experiments.arvlat_report.VARIANTS: the configurations `arvlat-report` trains and measures.
ARVLAT_CONFIGS = ("old", "new", "recursive", "n_rec3", "exit_0.95", "exit_0.99")
