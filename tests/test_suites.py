"""Suite scenes (envs.libero.suites): every model builds, runs in MuJoCo C and passes mjx.put_model (no
jit); the arenas of facts C.3; parked objects out of both cameras' view and out of contact; the
suite rollout (one compiled program per scene, a task per world) with the scripted experts on two
initial states of a few tasks per suite; the CLI's suite commands.

MuJoCo C only (MJX compiles far too slowly on a CPU for a unit test).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from arvla_jax import cli
from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax import sharding
from arvla_jax.evaluate import format_suite_table, make_suite_rollout, summarize
from arvla_jax.suite_eval import _condition_summary, evaluate_suite, evaluate_suites
from arvla_jax.experiments import reports
from arvla_jax.language import get_encoder
from envs.errors import ArvlaError
from envs.libero import scene as scene_lib
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.suites import SCENES, SUITES, build_suite_scene, get_scene, parking_slot, suite_tasks
from envs.libero.tasks import TASKS, get_task
from envs.libero.tasks.base import load_init_states
from envs.libero.tasks.paraphrases import HELD_OUT

SCENE_NAMES = sorted(SCENES)


def _suite_of(scene_name):
    return next(s for s in SUITES.values() if any(sc.name == scene_name for sc in s.scenes))


@pytest.fixture(scope="module")
def models():
    return {name: build_suite_scene(_suite_of(name).name, name) for name in SCENE_NAMES}


def test_model_counts_per_suite():
    assert {name: len(s.scenes) for name, s in SUITES.items()} == {
        "libero_spatial": 1, "libero_object": 1, "libero_goal": 1, "libero_10": 6}
    assert {s.name: s.max_steps for s in SUITES.values()} == {
        "libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
    for task in TASKS.values():
        spec = get_scene(task.scene)
        assert set(task.objects) <= set(spec.objects), task.name


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_scene_builds_steps_and_puts_to_mjx(models, name):
    m, info = models[name]
    spec = get_scene(name)
    assert info.object_names == spec.instance_names
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    for _ in range(40):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)   # explicit pairs only
    mjx.put_model(m)


ARENA_FACTS = {   # facts C.3: robot base (x, y) and agentview pose
    "tabletop": ((-0.66, 0.0), (0.6586, 0.0, 1.6104), (0.638, 0.305, 0.305, 0.638), 0.90),
    "floor": ((-0.6, 0.0), (0.8966, 0.0, 0.65), (0.618, 0.343, 0.343, 0.618), 0.0),
    "kitchen_table": ((-0.66, 0.0), (0.6586, 0.0, 1.6104), (0.638, 0.305, 0.305, 0.638), 0.90),
    "living_room_table": ((-0.51, 0.0), (0.6066, 0.0, 0.96), (0.618, 0.343, 0.343, 0.618), 0.41),
    "study_table": ((-0.75, 0.0), (0.4586, 0.0, 1.6104), (0.638, 0.305, 0.305, 0.638), 0.867),
}


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_arena_matches_libero(models, name):
    m, info = models[name]
    base_xy, cam_pos, cam_quat, top_z = ARENA_FACTS[get_scene(name).arena]
    np.testing.assert_allclose(m.body("link0").pos[:2], base_xy)
    cam = m.camera("agentview")
    np.testing.assert_allclose(m.cam_pos[cam.id], cam_pos)
    np.testing.assert_allclose(m.cam_quat[cam.id], np.asarray(cam_quat) / np.linalg.norm(cam_quat), atol=1e-6)
    assert m.cam_fovy[cam.id] == pytest.approx(45.0)
    assert info.table_top_z == pytest.approx(top_z)
    assert m.body("main_table").id > 0    # the support, whatever the arena (envs.perturb colours it)


# ------------------------------------------------------------------------------------------------
# parking

WRIST_FOVY_DEG = 75.0
MAX_WRIST_TILT_DEG = 30.0     # hand within 30 deg of pointing down


def _sphere_visible(cam_pos, cam_rot, fovy_deg, centre, radius, znear=0.01):
    """Whether a sphere can intersect a square-image pinhole camera's view frustum (conservative)."""
    p = cam_rot.T @ (centre - cam_pos)           # camera frame: looks along -z
    if p[2] > -znear + radius:                    # behind the near plane
        return False
    t = math.tan(math.radians(fovy_deg) / 2)
    n = math.sqrt(1 + t * t)
    for axis in (0, 1):
        for sign in (1, -1):
            if (sign * p[axis] + p[2] * t) / n > radius:   # outside this side plane
                return False
    return True


def _parked_spheres(m, d, bodies):
    out = []
    for g in range(m.ngeom):
        if int(m.body_rootid[m.geom_bodyid[g]]) in bodies and m.geom_group[g] <= 2:
            out.append((d.geom_xpos[g].copy(), float(m.geom_rbound[g])))
    return out


def _tilted_down_frames(max_tilt_deg, n=12):
    """Camera frames looking down, tilted by max_tilt_deg toward n azimuths (and straight down)."""
    frames = [np.diag([1.0, -1.0, -1.0])]
    for k in range(n):
        az = 2 * math.pi * k / n
        axis = np.array([-math.sin(az), math.cos(az), 0.0])
        a = math.radians(max_tilt_deg)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
        frames.append(R @ frames[0])
    return frames


PARKING_TASKS = ["libero_object/0", "libero_object/7", "libero_10/0", "libero_10/4", "libero_10/2", "libero_10/9",
                 "libero_spatial/0", "libero_goal/5", "libero_10/5"]   # the last three park only spares


@pytest.mark.parametrize("name", PARKING_TASKS)
def test_parked_objects_are_out_of_view_and_out_of_contact(models, name):
    task = get_task(name)
    m, info = models[task.scene]
    spec = get_scene(task.scene)
    parked = [o for o in spec.movable if o not in task.objects]
    assert parked, name
    body = dict(zip(info.object_names, info.object_body))
    d = mujoco.MjData(m)
    d.qpos[:] = load_init_states(task, m)[0]
    d.ctrl[list(info.arm_actuators)] = info.home_qpos
    mujoco.mj_forward(m, d)
    spheres = _parked_spheres(m, d, {body[o] for o in parked})
    # agentview: fixed, looks toward -x; parking starts 2.5 m behind it
    cam = m.camera("agentview").id
    for c, r in spheres:
        assert not _sphere_visible(d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3), m.cam_fovy[cam], c, r)
    # wrist camera: anywhere over the workspace, hand within 30 deg of pointing down
    top = info.table_top_z
    bx = info.robot_base_pos[0]
    for x in np.linspace(bx + 0.2, bx + 0.95, 4):
        for y in np.linspace(-0.5, 0.5, 5):
            for z in (top + 0.05, top + 0.3, top + 0.55):
                for R in _tilted_down_frames(MAX_WRIST_TILT_DEG):
                    for c, r in spheres:
                        assert not _sphere_visible(np.array([x, y, z]), R, WRIST_FOVY_DEG, c, r), (name, x, y, z)
    # physics: 1 s of rest, parked objects touch nothing but the support plane, and stay put
    start = {o: d.xpos[body[o]].copy() for o in parked}
    active = [body[o] for o in task.objects] + [b for n, b, a in zip(info.object_names, info.object_body,
                                                                      info.object_qpos_adr) if a < 0]
    for _ in range(200):
        mujoco.mj_step(m, d)
    table = m.body("main_table").id
    for i in range(d.ncon):
        b1, b2 = m.geom_bodyid[d.contact.geom1[i]], m.geom_bodyid[d.contact.geom2[i]]
        for o in parked:
            if body[o] in (b1, b2):
                other = b2 if b1 == body[o] else b1
                assert other == table, (name, o, m.body(other).name)
                assert other not in active
    for o in parked:
        np.testing.assert_allclose(d.xpos[body[o]], start[o], atol=2e-3)
        x, y, _ = parking_slot(spec, o)
        assert x > m.cam_pos[cam][0] + 2.0


def test_parking_slots_are_apart():
    for spec in SCENES.values():
        slots = np.array([parking_slot(spec, o)[:2] for o in spec.movable])
        gaps = np.linalg.norm(slots[:, None] - slots[None], axis=-1) + np.eye(len(slots))
        assert gaps.min() > 0.4, spec.name


def test_view_extent_is_pinned_against_parking(models):
    """The renderer's clip planes scale with stat.extent: parking 3 m away must not grow it."""
    for name, (m, _) in models.items():
        arena = scene_lib.ARENAS[get_scene(name).arena]
        if arena.view_extent_m is not None:
            assert m.stat.extent == pytest.approx(arena.view_extent_m), name
        assert m.stat.extent < 2.5, name


# ------------------------------------------------------------------------------------------------
# suite rollout with the experts: one program per scene, a task per world

EXPERT_TASKS = {   # per scene (one program each): tasks whose experts work (envs/libero/tasks/EXPERTS.md)
    "libero_spatial": (0, 4, 7, 9),
    "libero_object": (2, 7),
    "libero_goal": (0, 3, 7, 8),
    "libero_10/kitchen_scene6": (9,),
    "libero_10/living_room": (1,),
}


@pytest.mark.parametrize("scene", sorted(EXPERT_TASKS))
def test_experts_succeed_in_one_suite_program(scene):
    suite = scene.split("/")[0]
    tasks = [get_task(f"{suite}/{i}") for i in EXPERT_TASKS[scene]]
    env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in tasks), backend="c", render=False))
    n = 2
    rollout = jax.jit(make_suite_rollout(env, None, SUITES[suite].max_steps, expert=True))
    task_ids = jnp.repeat(jnp.arange(len(tasks)), n)
    init = jnp.tile(jnp.arange(n), len(tasks))
    result = jax.device_get(rollout(None, None, None, task_ids, init))
    np.testing.assert_array_equal(result["task_index"], np.asarray(task_ids))
    assert np.all(result["success"]), {t.name: result["success"][k * n:(k + 1) * n].tolist()
                                       for k, t in enumerate(tasks)}
    assert np.all(result["length"] < SUITES[suite].max_steps)
    assert np.all(result["healthy"]) and not np.any(result["nan_action"])   # the experts stay within the speed bound


def test_goal_is_per_world_not_per_program():
    """Same initial state, two goals: the open-drawer world succeeds, the turn-on world does not
    count the drawer."""
    env = LiberoEnv(EnvConfig(tasks=("libero_goal/0", "libero_goal/7"), backend="c", render=False))
    state = jax.jit(env.reset_to)(0)
    phys = state.pipeline_state
    adr = int(env.mj_model.jnt_qposadr[env.mj_model.joint("wooden_cabinet_1_middle_level").id])
    opened = phys.replace(qpos=phys.qpos.at[adr].set(-0.15))
    assert bool(env.goal_holds(opened, 0)) and not bool(env.goal_holds(opened, 1))
    assert not bool(env.goal_holds(phys, 0))


def test_format_suite_table_has_table1_columns():
    rows = [{"task": "libero_spatial/0", "success_rate": 0.5, "episodes": 2, "mean_length": 70.0,
             "instruction": "x"}]
    summaries = [{"suite": "libero_spatial", "policy": "expert", "success_rate": 0.5}]
    text = format_suite_table(rows, summaries)
    assert "LIBERO-Spatial" in text and "LIBERO-Long" in text and "50.0" in text


def test_cli_suite_expert_and_unknown_suite(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["expert", "--suite", "libero_90", "--run-dir", str(tmp_path)])
    assert exit_info.value.code == 2 and "libero_spatial" in capsys.readouterr().err
    cli.main(["expert", "--suite", "libero_object", "--episodes", "1", "--backend", "c", "--run-dir", str(tmp_path)])
    text = capsys.readouterr().out
    assert "libero_object/9" in text and "LIBERO-Object" in text
    assert (tmp_path / "expert_libero_object.json").exists()


def test_suite_tasks_per_scene_cover_the_suite():
    for suite in SUITES.values():
        names = [t.name for sc in suite.scenes for t in suite_tasks(suite.name, sc.name)]
        assert sorted(names) == sorted(t.name for t in suite_tasks(suite.name))


def test_suite_eval_of_a_policy_writes_table_json_and_a_video_per_task(tmp_path, capsys):
    """`arvla eval --suite ... --mesh data=4` after loading a run: an untrained tiny policy, 3 steps,
    1 episode, its 30 worlds (10 tasks x 3 conditions) split over the 4 forced host devices (padded
    to 32; the padding is in no row). Sharded and one-device episodes agree in test_sharding."""
    cfg = dataclasses.replace(policy_lib.ARVLATConfig.tiny(), image_size=32, vision_pool="spatial_softmax")
    params = policy_lib.init(jax.random.PRNGKey(0), cfg)
    stats = norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32),
                                 passthrough=np.zeros(7, bool))
    out = reports.suite_report(str(tmp_path), ["libero_goal"], n_episodes=1, backend="c", video_episodes=1,
                               conditions=("none", "distractor", "paraphrase"), perturb_seed=0, batch_worlds=None,
                               policy=(params, stats, cfg, get_encoder("hash")), max_steps=3,
                               mesh=sharding.mesh_from_flag("data=4"))
    assert len(out["rows"]) == 30 and [s["condition"] for s in out["suites"]] == ["none", "distractor", "paraphrase"]
    assert all(s["compiled_programs"] == 1 and s["conditions_in_program"] == 3 for s in out["suites"])
    assert len({r["scene_compile_s"] for r in out["rows"]}) == 1   # one compile for all three conditions
    assert all(r["episodes"] == 1 and r["mean_length"] == 3 for r in out["rows"])
    for r in out["rows"]:
        if r["condition"] == "paraphrase":
            assert r["policy_instruction"] in HELD_OUT[r["instruction"]]
    for r in out["rows"][:10]:
        assert (tmp_path / f"eval_{r['task'].replace('/', '_')}.mp4").stat().st_size > 0
    assert (tmp_path / "eval_libero_goal.json").exists()
    text = capsys.readouterr().out
    assert "LIBERO-Goal" in text and "arvlat [distractor]" in text and "arvlat [paraphrase]" in text


def test_conditions_in_one_program_match_separate_runs():
    """Worlds are independent: the in-distribution episodes give the same results alone, or batched
    with distractor worlds in padded calls of 8."""
    alone = evaluate_suite("libero_spatial", n_episodes=1, expert=True, policy_name="expert")
    both = evaluate_suite("libero_spatial", n_episodes=1, expert=True, policy_name="expert",
                          conditions=("none", "distractor"), batch_worlds=8)
    assert [r["condition"] for r in both["rows"]] == ["none"] * 10 + ["distractor"] * 10
    for a, b in zip(alone["rows"], both["rows"][:10]):
        assert (a["task"], a["successes"], a["mean_length"]) == (b["task"], b["successes"], b["mean_length"])
    assert set(both["conditions"]) == {"none", "distractor"}
    assert both["conditions"]["none"]["success_rate"] == alone["suite"]["success_rate"] == 1.0


def test_unhealthy_worlds_are_a_column_of_their_own_not_in_success():
    """A world whose policy sent NaN (held still instead) or whose physics broke counts apart."""
    ok = summarize("libero_spatial/0", {"success": np.array([True, False]), "length": np.array([4, 9]),
                                        "nan_action": np.array([False, False]), "healthy": np.array([True, True]),
                                        "unhealthy_step": np.array([-1, -1])}, 1.0, policy_name="arvlat")
    bad = summarize("libero_spatial/1", {"success": np.array([True, False, False]), "length": np.array([3, 2, 9]),
                                         "nan_action": np.array([False, True, False]),
                                         "healthy": np.array([True, False, True]),
                                         "unhealthy_step": np.array([-1, 1, -1])}, 1.0, policy_name="arvlat")
    assert (bad["episodes"], bad["successes"], bad["success_rate"], bad["mean_length"]) == (3, 1, 0.5, 6.0)
    assert (bad["unhealthy"], bad["unhealthy_episodes"], bad["unhealthy_steps"]) == (1, [1], [1])
    summary = _condition_summary([dict(ok, condition="none"), dict(bad, condition="none")], "libero_spatial",
                                 "arvlat", "none", {})
    assert summary["episodes"] == 5 and summary["successes"] == 2 and summary["success_rate"] == 0.5  # 2 of 4 healthy
    assert summary["unhealthy"] == summary["excluded_from_success"] == 1
    assert summary["unhealthy_episodes"] == {"libero_spatial/1": [1]}
    lines = format_suite_table([ok, bad], [summary]).splitlines()
    assert "unhealthy" in lines[0] and lines[3].split()[:5] == ["libero_spatial/1", "50.0%", "3", "6.0", "1"]
    assert lines[-1].split() == ["arvlat", "50.0", "-", "-", "-", "1"]


def test_suites_compiled_ahead_give_the_results_of_one_suite_at_a_time():
    """Two suites' scene programs compiled by two threads ahead of their runs: the same rows as each
    suite evaluated alone, compiling each scene when it starts; the runs wait at most as long as
    the compiles took, and the second suite ends after the first."""
    kw = dict(n_episodes=1, expert=True, policy_name="expert", max_steps=2)
    ahead = evaluate_suites(("libero_spatial", "libero_goal"), compile_workers=2, **kw)
    assert list(ahead) == ["libero_spatial", "libero_goal"]
    for suite, out in ahead.items():
        alone = evaluate_suite(suite, compile_workers=0, **kw)
        assert ([(r["task"], r["successes"], r["mean_length"]) for r in out["rows"]]
                == [(r["task"], r["successes"], r["mean_length"]) for r in alone["rows"]])
        s, a = out["suite"], alone["suite"]
        assert s["compile_s"] > 0 and s["compile_wait_s"] <= s["compile_s"] + 0.05
        assert a["compile_wait_s"] >= a["compile_s"] and a["span_s"] >= a["compile_s"] + a["wall_s"]
    assert ahead["libero_goal"]["suite"]["span_s"] > ahead["libero_spatial"]["suite"]["span_s"]
    with pytest.raises(ArvlaError, match="compile_workers must be >= 0"):
        evaluate_suite("libero_spatial", compile_workers=-1, **kw)
    with pytest.raises(ArvlaError, match="each suite to evaluate once"):
        evaluate_suites(("libero_goal", "libero_goal"), **kw)
    with pytest.raises(TypeError, match="workers"):
        evaluate_suites(("libero_goal",), workers=2, **kw)


def test_suite_rerun_skips_the_scenes_already_written(tmp_path):
    kw = dict(n_episodes=1, expert=True, policy_name="expert", max_steps=2, resume_dir=str(tmp_path))
    path = tmp_path / "expert_scene_libero_spatial.json"
    on_disk = []
    first = evaluate_suite("libero_spatial", progress=lambda row: on_disk.append(path.exists()), **kw)
    assert on_disk == [True] * 10   # the scene is written before its rows are reported and the next scene runs
    again = evaluate_suite("libero_spatial", **kw)
    assert all(r["resumed"] for r in again["rows"]) and again["suite"]["resumed_scenes"] == 1
    assert again["suite"]["compile_s"] == 0.0
    assert ([(r["task"], r["successes"], r["mean_length"], r["unhealthy"]) for r in again["rows"]]
            == [(r["task"], r["successes"], r["mean_length"], r["unhealthy"]) for r in first["rows"]])
    written = path.read_text()
    with pytest.raises(ArvlaError, match=r"expert_scene_libero_spatial\.json .*max_steps=2.*max_steps=3"):
        evaluate_suite("libero_spatial", **dict(kw, max_steps=3))
    assert path.read_text() == written
