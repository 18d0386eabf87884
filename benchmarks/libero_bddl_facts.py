"""Extract the facts of LIBERO's 40 benchmark tasks from its BDDL files into one JSON data file.

    pip download --no-deps libero && tar xzf libero-0.1.1.tar.gz
    python benchmarks/libero_bddl_facts.py libero-0.1.1/libero/libero/bddl_files

writes envs/libero/tasks/libero_bddl_facts.json (committed, so tests need no `libero`): per
task "<suite>/<index>", in LIBERO's task order, the BDDL file name, the instruction LIBERO's
benchmark derives from that name (the scene prefix dropped, underscores as spaces) and the
parsed problem (envs.libero.bddl). The order of each suite is LIBERO's benchmark task map.
"""

from __future__ import annotations

import argparse
import json
import os
import re

from envs.libero import bddl

OUT = os.path.join(os.path.dirname(__file__), "..", "envs", "libero", "tasks", "libero_bddl_facts.json")

# LIBERO's benchmark task order (libero/libero/benchmark/libero_suite_task_map.py), by file stem
TASK_ORDER = {
    "libero_spatial": [f"pick_up_the_black_bowl_{w}_and_place_it_on_the_plate" for w in (
        "between_the_plate_and_the_ramekin", "next_to_the_ramekin", "from_table_center", "on_the_cookie_box",
        "in_the_top_drawer_of_the_wooden_cabinet", "on_the_ramekin", "next_to_the_cookie_box", "on_the_stove",
        "next_to_the_plate", "on_the_wooden_cabinet")],
    "libero_object": [f"pick_up_the_{w}_and_place_it_in_the_basket" for w in (
        "alphabet_soup", "cream_cheese", "salad_dressing", "bbq_sauce", "ketchup", "tomato_sauce", "butter", "milk",
        "chocolate_pudding", "orange_juice")],
    "libero_goal": [
        "open_the_middle_drawer_of_the_cabinet", "put_the_bowl_on_the_stove", "put_the_wine_bottle_on_top_of_the_cabinet",
        "open_the_top_drawer_and_put_the_bowl_inside", "put_the_bowl_on_top_of_the_cabinet",
        "push_the_plate_to_the_front_of_the_stove", "put_the_cream_cheese_in_the_bowl", "turn_on_the_stove",
        "put_the_bowl_on_the_plate", "put_the_wine_bottle_on_the_rack"],
    "libero_10": [
        "LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket",
        "LIVING_ROOM_SCENE2_put_both_the_cream_cheese_box_and_the_butter_in_the_basket",
        "KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it",
        "KITCHEN_SCENE4_put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet_and_close_it",
        "LIVING_ROOM_SCENE5_put_the_white_mug_on_the_left_plate_and_put_the_yellow_and_white_mug_on_the_right_plate",
        "STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_back_compartment_of_the_caddy",
        "LIVING_ROOM_SCENE6_put_the_white_mug_on_the_plate_and_put_the_chocolate_pudding_to_the_right_of_the_plate",
        "LIVING_ROOM_SCENE1_put_both_the_alphabet_soup_and_the_cream_cheese_box_in_the_basket",
        "KITCHEN_SCENE8_put_both_moka_pots_on_the_stove",
        "KITCHEN_SCENE6_put_the_yellow_and_white_mug_in_the_microwave_and_close_it"],
}


def instruction_from_stem(stem: str) -> tuple[str, str]:
    """(scene, instruction) of a BDDL file stem: 'KITCHEN_SCENE3_turn_on_...' -> ('KITCHEN_SCENE3', 'turn on ...')."""
    m = re.match(r"^((?:[A-Z]+_)*SCENE\d+)_(.*)$", stem)
    scene, rest = (m.group(1), m.group(2)) if m else ("", stem)
    return scene, rest.replace("_", " ")


def extract(bddl_root: str) -> dict:
    tasks = {}
    for suite, stems in TASK_ORDER.items():
        for index, stem in enumerate(stems):
            path = os.path.join(bddl_root, suite, stem + ".bddl")
            with open(path) as f:
                problem = bddl.parse_problem(f.read())
            scene, instruction = instruction_from_stem(stem)
            tasks[f"{suite}/{index}"] = {"file": f"{suite}/{stem}.bddl", "scene": scene, "instruction": instruction,
                                         **bddl.problem_to_json(problem)}
    return {"source": "LIBERO 0.1.1 (PyPI sdist), libero/libero/bddl_files", "tasks": tasks}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bddl_root", help="libero/libero/bddl_files of an unpacked libero sdist")
    parser.add_argument("--out", default=OUT)
    args = parser.parse_args()
    facts = extract(args.bddl_root)
    with open(args.out, "w") as f:
        json.dump(facts, f, indent=1)
        f.write("\n")
    print(f"{len(facts['tasks'])} tasks -> {os.path.normpath(args.out)}")


if __name__ == "__main__":
    main()
