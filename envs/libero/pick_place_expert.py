"""The single pick-and-place expert of one task (the form the first tasks used), on top of the
plan expert of `envs.libero.experts`: `expert_for_task(env)` -> (config, index, step_fn, init_fn)."""

from __future__ import annotations

import dataclasses

import jax

from envs.libero.expert_plans import ExpertConfig, ExpertPlan, grasp_geometry, task_expert
from envs.libero.experts import ExpertState, expert_init, expert_step
from envs.libero.objects import object_type
from envs.physics import PhysState

__all__ = ["PickPlaceConfig", "PickPlaceIndex", "expert_for_task", "pick_place_action"]


@dataclasses.dataclass(frozen=True)
class PickPlaceConfig:
    grasp_radius_m: float  # object origin -> middle of the grasped wall, horizontally
    grasp_height_m: float  # TCP height above the object origin when grasping
    n_walls: int = 8  # walls around the object, the first at the object's yaw
    expert: ExpertConfig | None = None
    plan: ExpertPlan | None = None


@dataclasses.dataclass(frozen=True)
class PickPlaceIndex:
    pick_body: int
    place_body: int
    tcp_site: int
    finger_qpos_adr: tuple[int, int]
    robot_base_xy: tuple[float, float]
    table_top_z: float


def pick_place_action(cfg: PickPlaceConfig, idx: PickPlaceIndex, phys: PhysState, est: ExpertState):
    """One step of the task's plan expert: (LIBERO action [7], next ExpertState)."""
    del idx
    return expert_step(cfg.expert, cfg.plan, phys, est)


def expert_for_task(env):
    """(config, index, step_fn, init_fn) of the scripted expert of `env.task` (its first task)."""
    task, info = env.task, env.scene
    cfg, plans = task_expert(env)
    plan = jax.tree.map(lambda x: x[0], plans)
    pick, place = task.pick, task.place
    radius, height, n_walls, _, _ = grasp_geometry(object_type(pick))
    idx = PickPlaceIndex(pick_body=env.body[pick], place_body=env.body.get(place, -1), tcp_site=info.tcp_site,
                         finger_qpos_adr=tuple(info.finger_qpos_adr), robot_base_xy=cfg.robot_base_xy,
                         table_top_z=float(info.table_top_z))
    return (PickPlaceConfig(grasp_radius_m=radius, grasp_height_m=height, n_walls=n_walls, expert=cfg, plan=plan),
            idx, pick_place_action, expert_init)
