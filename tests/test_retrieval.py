"""Retrieval-VLA: renderer keypoints, the adaptive k-means, eq. 1's blend, frame matching, the
memory file, and the wrapper agent inside the one rollout on LIBERO's Franka."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import keypoints as kp_lib
from arvla_jax import retrieval
from arvla_jax import retrieval_memory as mem_lib
from arvla_jax.agents import policy_agent
from arvla_jax.demos import Episode, read_demos, write_demos
from envs import physics as phys_lib
from envs.errors import ArvlaError
from envs.libero.env import EnvConfig, LiberoEnv
from envs.rollout import Agent, rollout, unit_clip

CFG = kp_lib.KeypointConfig(image_size=48, radius_m=0.04, max_objects=3)
TASK = "libero_spatial/0"


@pytest.fixture(scope="module")
def env():
    return LiberoEnv(EnvConfig(task=TASK, backend="c", render=False))


@pytest.fixture(scope="module")
def scene_keypoints(env):
    """Keypoints of the task's objects (bowl, plate, gripper) at two stored initial states."""
    names = kp_lib.task_objects(env.task, env.scene.object_names, CFG)
    spec = kp_lib.camera_spec(env.mj_model, CFG)
    masks = jnp.asarray(kp_lib.object_geom_masks(env.mj_model, names))
    ctrl = jnp.zeros(env.mj_model.nu, jnp.float32)

    def one(qpos):
        phys = phys_lib.initial_state(env.physics, qpos, ctrl)
        return kp_lib.keypoints_from_physics(spec, phys, masks, CFG), phys.xpos

    kps, xpos = jax.device_get(jax.jit(jax.vmap(one))(env.init_qpos[:2]))
    return names, kps, xpos


def test_task_objects(env):
    names = kp_lib.task_objects(env.task, env.scene.object_names, CFG)
    assert names == ("akita_black_bowl_1", "plate_1", "gripper")
    masks = kp_lib.object_geom_masks(env.mj_model, names + ("not_in_scene",))
    bowl = env.body["akita_black_bowl_1"]
    np.testing.assert_array_equal(masks[0], np.asarray(env.mj_model.geom_bodyid) == bowl)
    assert masks[2].sum() >= 3 and not masks[3].any()


def test_keypoints_lie_on_the_objects(env, scene_keypoints):
    """Every keypoint lies within the object's extent (its geoms' bounding spheres around the
    body), the mean of an object's keypoints within 3 cm of the body's position."""
    names, kps, xpos = scene_keypoints
    m = env.mj_model
    for w in range(2):
        for i, name in enumerate(names[:2]):
            body = env.body[name]
            geoms = np.nonzero(np.asarray(m.geom_bodyid) == body)[0]
            extent = max(np.linalg.norm(m.geom_pos[g]) + m.geom_rbound[g] for g in geoms)
            pts = kps.points[w, i][kps.valid[w, i]]
            assert 1 <= len(pts) <= CFG.max_keypoints
            dist = np.linalg.norm(pts - xpos[w, body], axis=1)
            assert np.all(dist <= extent + 0.005), (name, dist, extent)
            assert np.linalg.norm(pts.mean(0)[:2] - xpos[w, body, :2]) < 0.03
    # the two initial states place the bowl differently, and the keypoints follow it
    shift = xpos[1, env.body[names[0]]] - xpos[0, env.body[names[0]]]
    assert np.linalg.norm(shift) > 0.005
    np.testing.assert_allclose(kps.points[1, 0][kps.valid[1, 0]].mean(0)[:2],
                               kps.points[0, 0][kps.valid[0, 0]].mean(0)[:2] + shift[:2], atol=0.02)


def test_adaptive_count_grows_with_size():
    """A 1 cm blob takes 1 keypoint, a 24 cm bar at r = 3 cm at least ceil(24 / 6) = 4, with every
    point within r of a centre; a 1 m bar needs more than 8 and stops at 8."""
    cfg = kp_lib.KeypointConfig(radius_m=0.03, iters=8)
    rng = np.random.default_rng(0)
    blob = rng.normal(0, 0.003, (200, 3))
    bar = np.stack([np.linspace(0, 0.24, 200), np.zeros(200), np.zeros(200)], 1)
    long_bar = bar * (1.0 / 0.24)
    pts = jnp.asarray(np.stack([blob, bar, long_bar]), jnp.float32)
    weight = jnp.ones((3, 200)).at[:, 150:].set(0.0).at[1, 150:].set(1.0)
    run = jax.jit(jax.vmap(lambda p, w: kp_lib.adaptive_kmeans(p, w, cfg)))
    centres, count = jax.device_get(run(pts, weight))
    assert count.tolist()[0] == 1 and count[2] == 8
    assert 4 <= count[1] <= 8
    d = np.linalg.norm(bar[:, None] - centres[1, None, :count[1]], axis=-1).min(1)
    assert d.max() <= 0.03 + 1e-6
    # masked-out points are ignored: the blob's centre is the mean of its first 150 points
    np.testing.assert_allclose(centres[0, 0], blob[:150].mean(0), atol=1e-5)
    _, empty = jax.device_get(jax.jit(lambda p: kp_lib.adaptive_kmeans(p, jnp.zeros(200), cfg))(pts[0]))
    assert empty == 0


def test_blend_limits():
    base, demo = jnp.array([0.5, -0.2, 1.0]), jnp.array([-1.0, 0.3, 0.0])
    np.testing.assert_allclose(retrieval.blend(base, demo, 0.02, 1e9), base)
    np.testing.assert_allclose(retrieval.blend(base, demo, 0.0, 20.0), demo)
    np.testing.assert_allclose(retrieval.blend(base, demo, jnp.inf, 5.0), base)
    w = np.exp(-10.0 * 0.05)
    np.testing.assert_allclose(retrieval.blend(base, demo, 0.05, 10.0), w * demo + (1 - w) * base, rtol=1e-6)


def _synthetic_demo(t_len=12, m=2, k=8):
    """Keypoints that move 1 cm along x per frame; object 1 has 3 keypoints, object 0 has 5."""
    rng = np.random.default_rng(1)
    base = rng.normal(0, 0.05, (m, k, 3)).astype(np.float32)
    pts = base[None] + (0.01 * np.arange(t_len, dtype=np.float32))[:, None, None, None] * np.array([1, 0, 0])
    valid = np.zeros((t_len, m, k), bool)
    valid[:, 0, :5] = True
    valid[:, 1, :3] = True
    return pts.astype(np.float32), valid


def test_distance_and_frame_matching():
    pts, valid = _synthetic_demo()
    dist, match = jax.jit(retrieval.keypoint_distance), jax.jit(retrieval.match_frame)  # one compile each
    d0 = dist(pts[3], valid[3], pts[3], valid[3])
    assert float(d0) == 0.0
    # a permutation of the keypoints within an object is the same set
    perm = pts[3].copy()
    perm[0, :5] = perm[0, [4, 2, 0, 1, 3]]
    assert float(dist(perm, valid[3], pts[3], valid[3])) == pytest.approx(0.0, abs=1e-7)
    # a rigid 2 cm shift of every keypoint: d = 2 cm when the shift is below the keypoint spacing
    shifted = pts[3] + np.array([0, 0, 0.002], np.float32)
    assert float(dist(shifted, valid[3], pts[3], valid[3])) == pytest.approx(0.002, rel=1e-3)
    none = np.zeros_like(valid[3])
    assert np.isinf(float(dist(pts[3], none, pts[3], valid[3])))
    cur = kp_lib.Keypoints(points=jnp.asarray(pts[7] + 0.001), valid=jnp.asarray(valid[7]), count=jnp.array([5, 3]))
    frame, d = match(cur, pts, valid, 12, 0)
    assert int(frame) == 7 and float(d) < 0.003
    assert int(match(cur, pts, valid, 12, 9)[0]) == 9   # progress pointer: forward only
    assert int(match(cur, pts, valid, 5, 0)[0]) == 4    # frames past the demo's length ignored


def _memory(meta_cfg=CFG, encoder="hash", objects=("akita_black_bowl_1", "gripper", "plate_1")):
    pts, valid = _synthetic_demo(m=3)
    n, t = 2, pts.shape[0]
    arrays = {"lang": np.eye(2, 4, dtype=np.float32), "keypoints": np.stack([pts] * n),
              "kp_valid": np.stack([valid] * n), "actions": np.linspace(-1, 1, n * t * 7, dtype=np.float32).reshape(n, t, 7),
              "length": np.array([t, t - 2], np.int32), "object_ids": np.array([[0, 2, 1], [0, 2, -1]], np.int32)}
    meta = {"version": mem_lib.MEMORY_VERSION, "encoder": encoder, "encoder_dim": 4,
            "keypoint_cfg": dataclasses.asdict(meta_cfg), "objects": list(objects), "tasks": [TASK] * n,
            "instructions": ["a", "b"], "sources": ["x:demo_0", "x:demo_1"], "n_per_task": 20}
    return mem_lib.Memory(arrays=arrays, meta=meta)


def test_memory_round_trip_and_refusals(tmp_path):
    memory = _memory()
    path = mem_lib.save_memory(memory, mem_lib.memory_path(tmp_path))
    assert path == tmp_path / mem_lib.MEMORY_FILE
    back = mem_lib.load_memory(path, encoder_name="hash", cfg=CFG)
    assert back.meta == memory.meta and back.keypoint_cfg == CFG
    for k in mem_lib.ARRAY_KEYS:
        np.testing.assert_array_equal(back.arrays[k], memory.arrays[k])
        assert back.arrays[k].dtype == memory.arrays[k].dtype
    with pytest.raises(ArvlaError, match="encoder 'hash', not 'minilm'"):
        mem_lib.load_memory(path, encoder_name="minilm")
    with pytest.raises(ArvlaError, match="another keypoint camera set.*camera"):
        mem_lib.load_memory(path, cfg=dataclasses.replace(CFG, camera="eye_in_hand"))
    with pytest.raises(ArvlaError, match="does not exist"):
        mem_lib.load_memory(tmp_path / "none.npz")
    # demos without the simulator state cannot be re-rendered: refused, naming the file
    t = 3
    ep = Episode(actions=np.zeros((t, 7), np.float32), agentview_rgb=np.zeros((t, 4, 4, 3), np.uint8),
                 eye_in_hand_rgb=np.zeros((t, 4, 4, 3), np.uint8), ee_pos=np.zeros((t, 3), np.float32),
                 ee_ori=np.zeros((t, 4), np.float32), gripper_states=np.zeros((t, 2), np.float32),
                 joint_states=np.zeros((t, 7), np.float32), rewards=np.zeros(t, np.float32),
                 dones=np.zeros(t, np.uint8), success=True)
    demo_path = write_demos(tmp_path / "old_demo.hdf5", [ep], instruction="x", env_args={"task": TASK},
                            problem_name=TASK)

    with_state = dataclasses.replace(ep, sim_qpos=np.arange(3 * 5, dtype=np.float32).reshape(3, 5))
    write_demos(tmp_path / "new_demo.hdf5", [with_state], instruction="x", env_args={"task": TASK}, problem_name=TASK)
    np.testing.assert_array_equal(read_demos(tmp_path / "new_demo.hdf5").episodes[0].sim_qpos, with_state.sim_qpos)
    assert read_demos(demo_path).episodes[0].sim_qpos is None

    class Encoder:
        name, dim = "hash", 4

    with pytest.raises(ArvlaError, match="old_demo.hdf5.*no 'sim_qpos'"):
        mem_lib.build_memory(demo_path, Encoder())


def test_memory_built_from_recorded_states(env, scene_keypoints, tmp_path):
    """build_memory re-renders each frame's sim_qpos: its keypoints are those of the same states
    taken directly, its objects and instruction rows are the task's."""
    names, kps, _ = scene_keypoints
    t = 2
    ep = Episode(actions=np.full((t, 7), 0.25, np.float32), agentview_rgb=np.zeros((t, 4, 4, 3), np.uint8),
                 eye_in_hand_rgb=np.zeros((t, 4, 4, 3), np.uint8), ee_pos=np.zeros((t, 3), np.float32),
                 ee_ori=np.zeros((t, 4), np.float32), gripper_states=np.zeros((t, 2), np.float32),
                 joint_states=np.zeros((t, 7), np.float32), rewards=np.zeros(t, np.float32),
                 dones=np.zeros(t, np.uint8), success=True, sim_qpos=np.asarray(env.init_qpos[:2]))
    path = write_demos(tmp_path / "demo.hdf5", [ep, ep], instruction=env.task.instruction,
                       env_args={"task": TASK}, problem_name=TASK)

    class Encoder:
        name, dim = "hash", 3

        def encode(self, texts):
            return np.array([[3.0, 4.0, 0.0]] * len(texts), np.float32)

    memory = mem_lib.build_memory(path, Encoder(), n_per_task=1, cfg=CFG)
    a = memory.arrays
    assert a["lang"].shape == (1, 3) and np.allclose(a["lang"], [[0.6, 0.8, 0.0]])
    assert [memory.objects[i] for i in a["object_ids"][0]] == list(names) and a["length"].tolist() == [2]
    np.testing.assert_array_equal(a["kp_valid"][0], kps.valid)
    np.testing.assert_allclose(np.where(kps.valid[..., None], a["keypoints"][0], 0),
                               np.where(kps.valid[..., None], kps.points, 0), atol=1e-5)
    np.testing.assert_array_equal(a["actions"][0], ep.actions)


class ConstantBase:
    """A base policy config of another kind (as RemotePolicy is): its own agent, a fixed action."""

    def make_agent(self, params, stats, lang_emb, frame):
        return Agent(lambda state: (), lambda carry, state, key: (params, carry, {"base": params}))


@pytest.fixture(scope="module")
def wrapped_rollout(env):
    memory = _memory()
    policy = retrieval.RetrievalPolicy(base=ConstantBase(), keypoints=CFG, objects=memory.objects, progress=True)

    def record(state, action, aux, next_state):
        return {"action": action, **{k: v for k, v in aux.items() if k.startswith(("retrieval", "base"))}}

    def one(params, lang, init_index):
        agent = policy_agent(params, policy, None, lang, env=env)
        return rollout(env, agent, env.reset_to(init_index), 3, sanitize=unit_clip, record=record).steps

    run = jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))
    return memory, run


def test_wrapper_inside_the_rollout(wrapped_rollout):
    """lambda -> inf: the base action; lambda = 0: the matched demo frame's action; retrieval by
    instruction (world 1's embedding is demo 1's); the progress pointer never goes back."""
    memory, run = wrapped_rollout
    base_action = jnp.array([0.1, -0.2, 0.0, 0.0, 0.0, 0.05, -1.0])
    lang = jnp.asarray(memory.arrays["lang"] * 3.0)  # scale: cosine ignores it
    far = jax.device_get(run(retrieval.retrieval_params(base_action, memory.arrays, 1e9), lang, jnp.arange(2)))
    np.testing.assert_allclose(far["action"], np.broadcast_to(base_action, far["action"].shape), atol=1e-6)
    assert far["retrieval_demo"].tolist() == [[0, 0, 0], [1, 1, 1]]
    assert np.all(np.isfinite(far["retrieval_d"])) and np.all(far["retrieval_d"] > 0)
    near = jax.device_get(run(retrieval.retrieval_params(base_action, memory.arrays, 0.0), lang, jnp.arange(2)))
    frames = near["retrieval_frame"]
    assert np.all(np.diff(frames, axis=1) >= 0) and np.all(frames[1] < memory.arrays["length"][1])
    want = memory.arrays["actions"][np.arange(2)[:, None], frames]
    np.testing.assert_allclose(near["action"], np.clip(want, -1, 1), atol=1e-6)
    with pytest.raises(ArvlaError, match="lambda"):
        retrieval.retrieval_params(base_action, memory.arrays, -1.0)
