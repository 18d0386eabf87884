"""envs.libero.bddl: the BDDL reader on a small inline problem, and its error messages."""

import pytest

from envs.errors import ArvlaError
from envs.libero import bddl

PROBLEM = """
(define (problem LIBERO_Kitchen_Tabletop_Manipulation)
  (:domain robosuite)
  (:language put both moka pots on the stove)   ; a comment (closing parens here: ))
    (:regions
      (flat_stove_init_region
          (:target kitchen_table)
          (:ranges (
              (-0.21000000000000002 -0.21 -0.19 -0.19)
            )
          )
          (:yaw_rotation (
              (0.0 3.14)
            )
          )
      )
      (cook_region
          (:target flat_stove_1)
      )
    )
  (:fixtures
    kitchen_table - kitchen_table
    flat_stove_1 - flat_stove
  )
  (:objects
    moka_pot_1 moka_pot_2 - moka_pot
    plate_1 - plate
  )
  (:obj_of_interest
    moka_pot_1
    flat_stove_1
  )
  (:init
    (On flat_stove_1 kitchen_table_flat_stove_init_region)
    (Turnon flat_stove_1)
  )
  (:goal
    (And (On moka_pot_1 flat_stove_1_cook_region) (turnon flat_stove_1))
  )
)
"""


def test_parse_problem_reads_every_section():
    p = bddl.parse_problem(PROBLEM)
    assert p.problem == "LIBERO_Kitchen_Tabletop_Manipulation"
    assert p.language == "put both moka pots on the stove"
    assert p.objects == {"moka_pot_1": "moka_pot", "moka_pot_2": "moka_pot", "plate_1": "plate"}
    assert list(p.fixtures.items()) == [("kitchen_table", "kitchen_table"), ("flat_stove_1", "flat_stove")]
    assert list(p.regions) == ["kitchen_table_flat_stove_init_region", "flat_stove_1_cook_region"]
    stove = p.regions["kitchen_table_flat_stove_init_region"]
    assert stove == bddl.Region("kitchen_table", ((-0.21000000000000002, -0.21, -0.19, -0.19),), ((0.0, 3.14),))
    assert p.regions["flat_stove_1_cook_region"] == bddl.Region("flat_stove_1", (), ())
    assert p.obj_of_interest == ("moka_pot_1", "flat_stove_1")
    assert p.init == (("on", "flat_stove_1", "kitchen_table_flat_stove_init_region"), ("turnon", "flat_stove_1"))
    assert p.goal == (("on", "moka_pot_1", "flat_stove_1_cook_region"), ("turnon", "flat_stove_1"))


def test_problem_to_json_round_trips_the_values():
    d = bddl.problem_to_json(bddl.parse_problem(PROBLEM))
    assert d["regions"]["kitchen_table_flat_stove_init_region"] == {
        "target": "kitchen_table", "ranges": [[-0.21000000000000002, -0.21, -0.19, -0.19]], "yaw_rotation": [[0.0, 3.14]]}
    assert d["goal"] == [["on", "moka_pot_1", "flat_stove_1_cook_region"], ["turnon", "flat_stove_1"]]


def test_read_sexpr_nests_and_refuses_unbalanced_text():
    assert bddl.read_sexpr("(a (b c) (d (e)))") == ["a", ["b", "c"], ["d", ["e"]]]
    with pytest.raises(ArvlaError, match="unclosed"):
        bddl.read_sexpr("(a (b c)")
    with pytest.raises(ArvlaError, match="unbalanced"):
        bddl.read_sexpr("(a))")
    with pytest.raises(ArvlaError, match="without a category"):
        bddl.parse_problem("(define (problem P) (:objects a_1 - a b_1))")
