"""Every `arvla` command's flags, in the order `arvla --help` lists the commands.

Each parser's `fn` is its command: it checks the arguments (`arvla_jax.cli.checks`), then imports
the command's module (`arvla_jax.cli.data`, `.evaluate`, `.train`, `.demo`, `.studies`, `.bench`)
by name and runs it. Those modules import the training, evaluation and rendering libraries (JAX,
MuJoCo-MJX, orbax, brax, OpenCV, ...) at their top, which takes seconds; the parser, its types
and the checks import none of them, so `arvla --help` and a mistyped name or path answer at once.
"""

from __future__ import annotations

import importlib

from arvla_jax.cli import checks, flags, interop_checks
from arvla_jax.cli import names as known


def command(module: str, name: str, check=checks.nothing):
    """`args -> result`: `check(args)`, then `arvla_jax.cli.<module>.<name>(args)`, importing the module then."""
    def run(args):
        check(args)
        # after the checks, before any device is touched: a multi-host run (JAX_COORDINATOR_ADDRESS,
        # SLURM) joins jax.distributed here (arvla_jax.sharding.init_distributed)
        importlib.import_module("arvla_jax.sharding").init_distributed()
        return getattr(importlib.import_module(f"arvla_jax.cli.{module}"), name)(args)

    run.__name__ = run.__qualname__ = name
    return run


def add_collect(sub) -> None:
    sp = sub.add_parser("collect", help="collect expert demonstrations as LIBERO HDF5")
    flags.libero(sp)
    flags.suite(sp, help="comma list of suites to collect instead of --task (libero_spatial, libero_object, "
                         "libero_goal, libero_10): one HDF5 per task in --out plus manifest.json, one compiled "
                         "program per scene; rerunning skips the tasks already complete")
    flags.n_demos(sp, help="successful demos per task (default: the preset's 50)")
    sp.add_argument("--out", default=None,
                    help="HDF5 path (default RUN_DIR/demos.hdf5); with --suite a directory (default RUN_DIR/demos)")
    flags.batch_worlds(sp, help="worlds per collection sweep (default: the preset's for --task, 100 for --suite); "
                                "each world holds both cameras' frames of every step on the device")
    flags.seed(sp, help="seed of the expert noise and the first initial state")
    flags.mesh(sp)
    sp.set_defaults(fn=command("data", "cmd_collect", checks.collect), task=None)


def add_expert(sub) -> None:
    sp = sub.add_parser("expert", help="expert success rate over the task's fixed initial states")
    flags.libero(sp)
    flags.suite(sp, help="comma list of suites to run instead of --task: libero_spatial, libero_object, "
                         "libero_goal, libero_10 (one compiled program per scene)")
    flags.episodes(sp, help="initial states per task (default: the preset's 50)")
    flags.perturb(sp, help="with --suite: comma list of perturbations to run the experts under (e.g. "
                           "none,distractor; the experts never look, so only distractor changes what they face)")
    flags.perturb_seed(sp)
    sp.add_argument("--render", action="store_true",
                    help="render both cameras every step while the experts run (--suite; for timing a full evaluation)")
    flags.batch_worlds(sp)
    flags.mesh(sp)
    sp.set_defaults(fn=command("evaluate", "cmd_expert"))


def add_train(sub) -> None:
    sp = sub.add_parser("train", help="train ARVLAT on demonstrations")
    flags.libero(sp)
    sp.add_argument("--demos", default=None,
                    help="HDF5 path (default RUN_DIR/demos.hdf5), a directory of them (one task per file, e.g. "
                         "`arvla collect --suite` output) or a comma list of files")
    flags.steps(sp)
    flags.batch_size(sp)
    flags.chunks(sp)
    flags.recursion(sp)
    flags.action_space(sp)
    flags.mesh(sp)
    sp.set_defaults(fn=command("train", "cmd_train", checks.train))


def add_dagger(sub) -> None:
    sp = sub.add_parser("dagger", help="DAgger: the policy drives, the scripted expert labels every visited state, "
                                       "rounds of rollout + training, resumable between rounds")
    flags.libero(sp, run_dir="runs/dagger")
    flags.suite(sp, help="comma list of suites to train one multi-task policy on instead of --task")
    sp.add_argument("--rounds", type=flags.POSITIVE, default=8, help="rollout + training rounds")
    sp.add_argument("--worlds", type=flags.POSITIVE, default=16,
                    help="worlds rolled out per round, spread over the tasks (at least one per task)")
    sp.add_argument("--round-steps", type=flags.POSITIVE, default=300, help="optimizer steps per round")
    sp.add_argument("--buffer-rounds", type=flags.POSITIVE, default=8,
                    help="rounds the on-device buffer holds; the oldest round is evicted first")
    sp.add_argument("--beta0", type=flags.fraction, default=1.0,
                    help="probability that a step executes the expert's action in round 0")
    sp.add_argument("--beta-decay", type=flags.fraction, default=0.5, help="beta of round r = beta0 * decay^r")
    sp.add_argument("--horizon", type=flags.POSITIVE, default=None,
                    help="control steps per rollout (default: the tasks' longest episode budget)")
    sp.add_argument("--labels", default="rebuilt", type=checks.one_of(known.DAGGER_LABELS, "label source"),
                    help="the labelling expert's memory: rebuilt from each state (default) or carried along the "
                         "episode")
    sp.add_argument("--action-bounds", default="symmetric",
                    type=checks.one_of(known.DAGGER_ACTION_BOUNDS, "action bounds"),
                    help="the normalised actions' bounds: symmetric, +-max(|p1|, |p99|) per dimension (default), "
                         "so the policy can follow corrections against the demos' motion; or percentile (p1, p99)")
    sp.add_argument("--mixing", default="step", type=checks.one_of(known.DAGGER_MIXING, "mixing"),
                    help="draw who drives (the expert with probability beta) per step (default) or per episode")
    sp.add_argument("--takeover", type=flags.std, default=0.0,
                    help="the expert's gate (HG-DAgger / LazyDAgger): where the policy's action differs from the "
                         "expert's by more than this in some dimension (LIBERO's action units; the gripper's is "
                         "about 2 where they disagree), the expert drives the next --takeover-steps steps, and only "
                         "the steps it drove are labelled frames (default 0: no gate, every visited state labelled)")
    sp.add_argument("--takeover-steps", type=flags.POSITIVE, default=10,
                    help="steps the expert drives once it takes over (default 10)")
    sp.add_argument("--demos", default=None,
                    help="expert demonstrations (HDF5 path, a directory of them or a comma list, as `arvla train` "
                         "takes): DAgger's first dataset, kept in the buffer for every round")
    sp.add_argument("--init-steps", type=flags.NON_NEGATIVE, default=0,
                    help="behaviour-cloning steps on --demos before round 0 (default 0)")
    sp.add_argument("--init-from", default=None, metavar="RUN_DIR",
                    help="start from a trained run's policy (e.g. `arvla train`'s run directory, same preset, "
                         "tasks and encoder) and its action statistics, instead of a fresh one")
    flags.batch_size(sp)
    flags.chunks(sp)
    flags.recursion(sp)
    flags.seed(sp, help="seed of the policy's initialisation, the mixture draws and the motion noise")
    flags.mesh(sp)
    sp.set_defaults(fn=command("train", "cmd_dagger"))


def add_eval(sub) -> None:
    sp = sub.add_parser("eval", help="closed-loop evaluation of a trained policy (LIBERO protocol)")
    flags.libero(sp)
    flags.episodes(sp)
    flags.video(sp, help="episodes to write to the MP4")
    flags.perturb(sp, help="comma list of perturbations to evaluate under: none, light, color, camera, distractor, "
                           "paraphrase (with --suite: all in one compiled program per scene)")
    flags.batch_worlds(sp)
    flags.perturb_seed(sp)
    flags.suite(sp, help="comma list of suites to evaluate instead of --task (per-task and per-suite table, JSON, "
                         "an MP4 per task of --video episodes, default 1)")
    flags.policy_server(sp)
    flags.mesh(sp)
    sp.set_defaults(fn=command("evaluate", "cmd_eval", checks.evaluate))


def add_retrieval_eval(sub) -> None:
    sp = sub.add_parser("retrieval-eval", help="Retrieval-VLA: the trained policy in RUN_DIR vs the same policy "
                                               "blended with a retrieved demonstration's actions (LIBERO protocol)")
    flags.libero(sp)
    flags.suite(sp, help="comma list of suites to evaluate instead of --task (one compiled program per scene)")
    sp.add_argument("--demos", default=None, help="HDF5 demos of `arvla collect` (file, directory or glob) the "
                                                  "retrieval memory is built from, beside them, on first use")
    sp.add_argument("--memory", default=None, help="the memory file (default: retrieval_memory.npz beside --demos)")
    sp.add_argument("--n-per-task", type=flags.POSITIVE, default=20, help="demos per task in the memory")
    sp.add_argument("--lambdas", default="5,10,20,30", type=checks.non_negative_list,
                    help="interpolation temperatures of eq. 1 (comma list)")
    sp.add_argument("--seeds", default="0", type=checks.int_list(0), help="perturbation seeds (comma list)")
    flags.episodes(sp)
    flags.perturb(sp, help="comma list of perturbations: none, light, color, camera, distractor, paraphrase")
    flags.batch_worlds(sp)
    sp.add_argument("--progress-pointer", action="store_true",
                    help="match only frames at or after the last matched one (a departure from the paper)")
    sp.add_argument("--keypoint-size", type=flags.POSITIVE, default=64, help="keypoint camera image size")
    sp.add_argument("--keypoint-radius", type=flags.std, default=0.03,
                    help="k-means radius r (m): clusters are added until every point lies within r of a centre")
    sp.add_argument("--no-gripper-keypoints", action="store_true",
                    help="keypoints of the task's objects only (the paper's); default: the gripper too")
    sp.add_argument("--out", default=None, help="where retrieval_eval.json goes (default RUN_DIR)")
    sp.set_defaults(fn=command("retrieval", "cmd_retrieval_eval", checks.retrieval_eval), task=None)


def add_serve(sub) -> None:
    sp = sub.add_parser("serve", help="serve a trained run over openpi's websocket policy protocol (LIBERO layout)")
    sp.add_argument("--run-dir", default="runs/latest", help="the trained run to serve")
    sp.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0: every interface)")
    sp.add_argument("--port", type=flags.POSITIVE, default=8000, help="port to listen on (openpi's default 8000)")
    sp.set_defaults(fn=command("serve", "cmd_serve", checks.serve))


def add_demo(sub) -> None:
    sp = sub.add_parser("demo", help="collect, train, evaluate and print a table on the small default")
    flags.libero(sp, run_dir="runs/demo")
    flags.n_demos(sp)
    flags.steps(sp)
    flags.batch_size(sp)
    flags.episodes(sp)
    flags.video(sp)
    flags.chunks(sp)
    flags.recursion(sp)
    sp.add_argument("--recipe", default=None, type=checks.one_of(known.DEMO_RECIPES, "recipe"),
                    help="bc: behaviour cloning on the demos; dagger: BC, then DAgger rounds driven by the "
                         "policy and labelled by the expert (default: the preset's)")
    sp.set_defaults(fn=command("demo", "cmd_demo"))


def add_ablation(sub) -> None:
    sp = sub.add_parser("ablation", help="SpinVLA ablation (paper Table 2): rows x seeds, in distribution and shifted")
    flags.libero(sp, run_dir="runs/ablation")
    flags.n_demos(sp)
    flags.steps(sp, help="train steps per run (default: the preset's)")
    flags.batch_size(sp)
    flags.episodes(sp, help="evaluation episodes per run and condition")
    flags.seeds(sp)
    flags.chunks(sp)
    sp.add_argument("--conditions", default="none,color,light",
                    type=checks.list_of(known.PERTURBATIONS, "perturbation"),
                    help="perturbations to evaluate under")
    sp.add_argument("--rows", default=None, type=checks.list_of(known.ABLATION_ROWS, "ablation row"),
                    help=f"subset of: {', '.join(known.ABLATION_ROWS)}")
    sp.add_argument("--report", action="store_true", help="only tabulate the evaluations already in RUN_DIR")
    flags.mesh(sp)
    sp.set_defaults(fn=command("studies", "cmd_ablation", checks.ablation))


def add_adapt(sub) -> None:
    sp = sub.add_parser("adapt", help="plain vs spectral LoRA adaptation to a perturbed look from few demos")
    flags.libero(sp, run_dir="runs/ablation")
    sp.add_argument("--base-run", default=None, help="trained run to adapt (default RUN_DIR/no_reg/seed0)")
    sp.add_argument("--condition", default="color",
                    type=checks.one_of(known.RENDER_PERTURBATIONS[1:], "visual perturbation"),
                    help="visual perturbation to adapt to: color, light, camera")
    sp.add_argument("--n-target-demos", type=flags.POSITIVE, default=10)
    sp.add_argument("--adapt-steps", type=flags.POSITIVE, default=None)
    flags.episodes(sp)
    flags.seeds(sp)
    sp.set_defaults(fn=command("studies", "cmd_adapt", checks.adapt))


def add_joint_variance(sub) -> None:
    sp = sub.add_parser("joint-variance", help="per-joint variance over normalised time (HeteroMotion Fig. 3)")
    sp.add_argument("--set", action="append", default=[], type=checks.named_globs,
                    help="NAME=GLOB[,GLOB]: demonstration files of one set")
    sp.add_argument("--bins", type=flags.POSITIVE, default=100, help="points of normalised time")
    sp.add_argument("--out", default="runs/joint_variance")
    sp.set_defaults(fn=command("studies", "cmd_joint_variance", checks.joint_variance))


def add_so101_collect(sub) -> None:
    sp = sub.add_parser("so101-collect", help="SO-101 HeteroMotion expert demos, one HDF5 per task")
    sp.add_argument("--tasks", default="all", type=checks.so101_tasks,
                    help="all, table2, downstream or a comma list of task names")
    flags.n_demos(sp, default=50)
    sp.add_argument("--out", default="data/so101", help="directory; files are OUT/<task>.hdf5")
    sp.add_argument("--width", type=flags.POSITIVE, default=128)
    sp.add_argument("--height", type=flags.POSITIVE, default=96)
    sp.add_argument("--no-render", action="store_true", help="skip the cameras (blank 1x1 frames; joint analysis only)")
    sp.add_argument("--batch", type=flags.POSITIVE, default=25, help="worlds per sweep")
    sp.add_argument("--noise", type=flags.std, default=0.02, help="joint noise (rad) on repeat passes over the states")
    flags.seed(sp)
    sp.set_defaults(fn=command("data", "cmd_so101_collect"))


def add_pretrain_scale(sub) -> None:
    sp = sub.add_parser("pretrain-scale", help="HeteroMotion Table 1: pretraining fraction vs downstream score")
    sp.add_argument("--demos", default="data/so101", help="directory of so101-collect files")
    sp.add_argument("--out", default="runs/pretrain_scale")
    flags.preset(sp, default="default", help="default or tiny", valid=known.PRETRAIN_SCALE_PRESETS)
    sp.add_argument("--fractions", default=None, type=checks.fraction_list, help="comma list, e.g. 0,0.1,0.25,0.5,1")
    sp.add_argument("--downstream", default=None, type=checks.list_of(known.SO101_TASKS, "HeteroMotion task"),
                    help=f"comma list of downstream tasks (default: {', '.join(known.SO101_DOWNSTREAM_TASKS)})")
    sp.add_argument("--pretrain-steps", type=flags.POSITIVE, default=None,
                    help="steps at 100 %% (scaled by the fraction)")
    sp.add_argument("--finetune-steps", type=flags.POSITIVE, default=None)
    sp.add_argument("--finetune-demos", type=flags.POSITIVE, default=None,
                    help="demos of each downstream task used for fine-tuning (the first N of its file)")
    flags.batch_size(sp)
    flags.episodes(sp, help="evaluation episodes per task")
    flags.seed(sp, default=None)
    flags.backend(sp, default=None, help="evaluation physics: c (CPU) or mjx (GPU)", valid=known.PHYSICS_BACKENDS)
    flags.mesh(sp)
    sp.set_defaults(fn=command("studies", "cmd_pretrain_scale", checks.pretrain_scale))


def add_arvlat_report(sub) -> None:
    sp = sub.add_parser("arvlat-report", help="ARVLAT paper Tables 3-7: old / new / recursive / N=3 / early exit "
                                              "trained on one DROID-style dataset, measured on held-out windows")
    sp.add_argument("--demos", default=None, help="LIBERO-layout HDF5 demos (file, directory or comma list), "
                                                  "converted to RUN_DIR/dataset on the first run")
    sp.add_argument("--run-dir", default="runs/arvlat_report")
    flags.preset(sp, help="policy size and training schedule: tiny or default")
    sp.add_argument("--configs", default=",".join(known.ARVLAT_CONFIGS),
                    type=checks.list_of(known.ARVLAT_CONFIGS, "configuration"),
                    help=f"comma list, the tables' column order (default: {','.join(known.ARVLAT_CONFIGS)})")
    flags.seeds(sp)
    flags.steps(sp, help="optimizer steps per configuration and seed (default: the preset's)")
    flags.batch_size(sp)
    sp.add_argument("--eval-windows", type=flags.POSITIVE, default=1500, help="held-out windows measured")
    sp.add_argument("--timing-batches", default="1,256", type=checks.int_list(1),
                    help="batch sizes timed (the largest also runs the predictions)")
    sp.add_argument("--encoder", default=None, type=checks.one_of(known.ENCODERS, "encoder"),
                    help="instruction encoder (default minilm)")
    sp.set_defaults(fn=command("studies", "cmd_arvlat_report"))


def add_init_states(sub) -> None:
    sp = sub.add_parser("init-states", help="regenerate a task's (or a whole suite's) stored initial states")
    flags.task(sp, help=None)
    flags.suite(sp, help="regenerate every task of this suite instead")
    sp.set_defaults(fn=command("data", "cmd_init_states"))


def add_bench(sub) -> None:
    sp = sub.add_parser("bench", help="throughput benchmarks, JSON lines")
    flags.task(sp, help=None)
    sp.add_argument("--what", default="physics,render,rollout,train",
                    type=checks.list_of(known.BENCH_ITEMS, "benchmark"),
                    help=f"comma list of: {', '.join(known.BENCH_ITEMS)}")
    sp.add_argument("--suites", default=",".join(known.LIBERO_SUITES),
                    type=checks.list_of(known.LIBERO_SUITES, "suite"),
                    help="suite_eval: the suites whose full protocol is timed")
    flags.episodes(sp, default=50, help="suite_eval: episodes per task")
    flags.batch_worlds(sp, help="suite_eval: worlds per call")
    sp.add_argument("--backends", default="c,mjx", type=checks.list_of(known.PHYSICS_BACKENDS, "backend"))
    sp.add_argument("--worlds", default="16,64", type=checks.int_list(1), help="comma list of world counts")
    flags.image_size(sp, default=128)
    sp.add_argument("--policy", default="tiny", type=checks.one_of(known.POLICY_SIZES, "policy size"),
                    help="policy size for rollout/train: tiny, default")
    sp.add_argument("--out", default="benchmarks/results.jsonl")
    sp.set_defaults(fn=command("bench", "cmd_bench"))


def add_export_lerobot(sub) -> None:
    sp = sub.add_parser("export-lerobot", help="HDF5 demos (SO-101 or Franka) as a LeRobotDataset v3.0 directory")
    sp.add_argument("--demos", default=None, help="HDF5 file, a directory of them or a comma list (one robot)")
    sp.add_argument("--out", default=None, help="directory to write the dataset to (new or empty)")
    sp.add_argument("--repo-id", default=None, help="the dataset's name for LeRobotDataset(repo_id, root=OUT)")
    sp.add_argument("--overwrite", action="store_true", help="replace what OUT holds")
    sp.set_defaults(fn=command("interop", "cmd_export_lerobot", interop_checks.export_lerobot))


def add_import_lerobot(sub) -> None:
    sp = sub.add_parser("import-lerobot", help="a LeRobotDataset v3.0's episodes as one HDF5 demo file")
    sp.add_argument("--root", default=None, help="the dataset's directory (holding meta/info.json)")
    sp.add_argument("--out", default=None, help="HDF5 file to write")
    sp.add_argument("--task-index", type=flags.NON_NEGATIVE, default=None,
                    help="the task whose episodes to import (needed when the dataset holds several)")
    sp.set_defaults(fn=command("interop", "cmd_import_lerobot", interop_checks.import_lerobot))


def add_plot(sub) -> None:
    sp = sub.add_parser("plot", help="training curves and success vs step of a run, from its JSONL logs, as PNG")
    sp.add_argument("--run-dir", default=None, help="a train, dagger or ablation run directory")
    sp.add_argument("--out", default=None, help="PNG path (default RUN_DIR/training_curves.png)")
    sp.set_defaults(fn=command("interop", "cmd_plot", interop_checks.plot))


# The order of `arvla --help`.
COMMANDS = (add_collect, add_expert, add_train, add_dagger, add_eval, add_retrieval_eval, add_demo, add_ablation, add_adapt, add_joint_variance,
            add_so101_collect, add_pretrain_scale, add_arvlat_report, add_init_states,
            add_export_lerobot, add_import_lerobot, add_plot, add_bench, add_serve)
