"""A reader for LIBERO's BDDL problem files (the facts only: no LIBERO code, no `libero` import).

A BDDL problem is one s-expression, `(define (problem NAME) (:domain robosuite) (:language ...)
(:regions ...) (:fixtures ...) (:objects ...) (:obj_of_interest ...) (:init ...) (:goal ...))`.
`read_sexpr` turns the text into nested lists of atoms; `parse_problem` turns those into a
`BddlProblem` of plain Python values, e.g. for LIBERO-Object's cream-cheese task::

    objects   {"cream_cheese_1": "cream_cheese", "basket_1": "basket", ...}
    regions   {"floor_bin_region": Region(target="floor", ranges=((-0.01, 0.25, 0.01, 0.27),), yaw=())}
    init      (("on", "cream_cheese_1", "floor_target_object_region"), ...)
    goal      (("in", "cream_cheese_1", "basket_1_contain_region"),)

A region is named as LIBERO's predicates name it, `<target>_<region>` (the target is a fixture
or an object instance), and its `ranges` are (x_min, y_min, x_max, y_max) boxes in the target's
frame, m (for a table or the floor: table-centred world axes, +x away from the robot). A typed
list `a_1 a_2 - cat` gives both instances the category. Predicate names are lower-cased (LIBERO
matches them case-blind); everything else keeps its case.
"""

from __future__ import annotations

import dataclasses

from envs.errors import ArvlaError

Sexpr = str | list  # an atom or a list of Sexpr


@dataclasses.dataclass(frozen=True)
class Region:
    target: str                                            # fixture or object the region belongs to
    ranges: tuple[tuple[float, float, float, float], ...]  # (x_min, y_min, x_max, y_max) boxes, m
    yaw: tuple[tuple[float, float], ...]                   # (lo, hi) yaw ranges, rad ((): none given)


@dataclasses.dataclass(frozen=True)
class BddlProblem:
    problem: str                                   # e.g. LIBERO_Floor_Manipulation
    language: str                                  # the :language text as written
    objects: dict[str, str]                        # movable instance -> category, in file order
    fixtures: dict[str, str]                       # fixture instance -> category, in file order
    regions: dict[str, Region]                     # "<target>_<region>" -> Region, in file order
    obj_of_interest: tuple[str, ...]
    init: tuple[tuple[str, ...], ...]              # (predicate, arg, ...)
    goal: tuple[tuple[str, ...], ...]              # the conjuncts of the goal's And, in order


def tokenize(text: str) -> list[str]:
    """'(', ')' and atoms; ';' starts a comment to the end of the line."""
    lines = [line.split(";", 1)[0] for line in text.splitlines()]
    return " ".join(lines).replace("(", " ( ").replace(")", " ) ").split()


def read_sexpr(text: str) -> Sexpr:
    """The one s-expression in `text` as nested lists of atom strings."""
    tokens = tokenize(text)
    stack: list[list] = [[]]
    for tok in tokens:
        if tok == "(":
            stack.append([])
        elif tok == ")":
            if len(stack) == 1:
                raise ArvlaError("BDDL: unbalanced ')'")
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok)
    if len(stack) != 1:
        raise ArvlaError(f"BDDL: {len(stack) - 1} unclosed '('")
    if len(stack[0]) != 1:
        raise ArvlaError(f"BDDL: expected one expression, got {len(stack[0])}")
    return stack[0][0]


def _typed_list(items: list) -> dict[str, str]:
    out: dict[str, str] = {}
    pending: list[str] = []
    it = iter(items)
    for tok in it:
        if tok == "-":
            category = next(it)
            out.update((name, category) for name in pending)
            pending = []
        else:
            pending.append(tok)
    if pending:
        raise ArvlaError(f"BDDL: instances without a category: {pending}")
    return out


def _numbers(rows: list) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in rows)


def _region(name: str, body: list) -> tuple[str, Region]:
    fields = {entry[0]: entry[1:] for entry in body}
    if ":target" not in fields:
        raise ArvlaError(f"BDDL: region {name!r} has no :target")
    target = fields[":target"][0]
    ranges = _numbers(fields[":ranges"][0]) if ":ranges" in fields else ()
    yaw = _numbers(fields[":yaw_rotation"][0]) if ":yaw_rotation" in fields else ()
    if any(len(r) != 4 for r in ranges) or any(len(y) != 2 for y in yaw):
        raise ArvlaError(f"BDDL: region {name!r}: ranges need 4 numbers, yaw_rotation 2")
    return f"{target}_{name}", Region(target, ranges, yaw)


def _predicate(expr: list) -> tuple[str, ...]:
    if not expr or any(isinstance(a, list) for a in expr):
        raise ArvlaError(f"BDDL: not a flat predicate: {expr}")
    return (expr[0].lower(),) + tuple(expr[1:])


def _goal(body: list) -> tuple[tuple[str, ...], ...]:
    if len(body) != 1:
        raise ArvlaError(f"BDDL: :goal holds {len(body)} expressions, expected one")
    expr = body[0]
    if isinstance(expr, list) and expr and isinstance(expr[0], str) and expr[0].lower() == "and":
        return tuple(_predicate(c) for c in expr[1:])
    return (_predicate(expr),)


def parse_problem(text: str) -> BddlProblem:
    """The facts of one BDDL problem file's text."""
    tree = read_sexpr(text)
    if not isinstance(tree, list) or not tree or tree[0] != "define":
        raise ArvlaError("BDDL: the file does not start with (define ...)")
    problem = ""
    sections: dict[str, list] = {}
    for entry in tree[1:]:
        if not isinstance(entry, list) or not entry:
            raise ArvlaError(f"BDDL: unexpected entry {entry!r}")
        if entry[0] == "problem":
            problem = entry[1]
        else:
            sections[entry[0]] = entry[1:]
    regions = dict(_region(r[0], r[1:]) for r in sections.get(":regions", []))
    return BddlProblem(
        problem=problem,
        language=" ".join(sections.get(":language", [])),
        objects=_typed_list(sections.get(":objects", [])),
        fixtures=_typed_list(sections.get(":fixtures", [])),
        regions=regions,
        obj_of_interest=tuple(sections.get(":obj_of_interest", [])),
        init=tuple(_predicate(p) for p in sections.get(":init", [])),
        goal=_goal(sections.get(":goal", [["And"]])),
    )


def problem_to_json(p: BddlProblem) -> dict:
    """A JSON-ready dict of `p` (lists for tuples)."""
    return {
        "problem": p.problem, "language": p.language, "objects": dict(p.objects), "fixtures": dict(p.fixtures),
        "regions": {name: {"target": r.target, "ranges": [list(b) for b in r.ranges],
                           "yaw_rotation": [list(y) for y in r.yaw]} for name, r in p.regions.items()},
        "obj_of_interest": list(p.obj_of_interest), "init": [list(i) for i in p.init],
        "goal": [list(g) for g in p.goal],
    }
