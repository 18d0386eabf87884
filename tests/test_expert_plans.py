"""envs.libero.expert_plans: the place-yaw turn of a pick_place step.

The turn is checked against a float64 NumPy formula, and the study task's plan row against its
stored initial states: every book must come out square to the caddy's slots after the turn.
"""

import math

import numpy as np

from envs.libero.expert_plans import place_turn_rad, plan_for_task
from envs.libero.suites import build_suite_scene
from envs.libero.tasks import get_task
from envs.libero.tasks.base import load_init_states


def _yaw_quat(yaw):
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def test_place_turn_is_the_shortest_half_turn_equivalent_float64():
    rng = np.random.default_rng(0)
    yaws = rng.uniform(-math.pi, math.pi, 200)
    goals = rng.uniform(-math.pi, math.pi, 200)
    turns = np.asarray([place_turn_rad(np.float32(g), _yaw_quat(y).astype(np.float32)) for y, g in zip(yaws, goals)])
    diff = goals - yaws
    expect = diff - math.pi * np.round(diff / math.pi)        # nearest multiple of pi removed
    np.testing.assert_allclose(turns, expect, atol=2e-5)
    assert np.all(np.abs(turns) <= math.pi / 2 + 1e-5)
    # after the turn the heading is the goal's, modulo pi
    residual = np.mod(yaws + turns - goals + math.pi / 2, math.pi) - math.pi / 2
    np.testing.assert_allclose(residual, 0.0, atol=3e-5)


def test_study_plan_turns_each_stored_book_square_to_the_caddy():
    task = get_task("libero_10/5")
    m, info = build_suite_scene(task.suite, task.scene)
    qpos = load_init_states(task, m)
    plan = plan_for_task(task, m, info, qpos)
    assert bool(plan.place_turn[0]) and float(plan.place_yaw[0]) == 0.0
    assert not np.any(np.asarray(plan.place_turn[1:]))
    adr = int(m.jnt_qposadr[m.body_jntadr[m.body("black_book_1").id]])
    book_yaw = 2 * np.arctan2(qpos[:, adr + 6], qpos[:, adr + 3])      # LIBERO's -90..-45 deg
    assert np.all((book_yaw > -math.pi / 2 - 0.01) & (book_yaw < -math.pi / 4 + 0.01))
    caddy = m.body("desk_caddy_1").id
    caddy_yaw = 2 * math.atan2(m.body_quat[caddy, 3], m.body_quat[caddy, 0])
    turns = np.asarray([place_turn_rad(plan.place_yaw[0], _yaw_quat(y).astype(np.float32)) for y in book_yaw])
    # the book's thin side (its x) ends along the caddy's x: the back slot's narrow side
    after = book_yaw + turns - caddy_yaw
    np.testing.assert_allclose(np.sin(after), 0.0, atol=1e-4)
    np.testing.assert_allclose(turns, -book_yaw, atol=1e-4)    # +45..+90 deg: the short way round
