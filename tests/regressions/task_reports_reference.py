"""Per-task reports computed from their definition, independently of the package.

A mission is given as data, not as a parsed formula: a list of tasks, each a dict with
``kind`` ("F", "G" or "U"), window ``a``, ``b`` (s) and its inner formulas as lists of
literals ``(place, op, c, negated)`` (``psi`` for F and G, ``left`` and ``right`` for U; an
empty list is ``true``). :func:`text` writes it in the scenario syntax.

:func:`expected` follows the textbook semantics with plain loops over the samples (times
(N,) s, positions (N, 2) m): a literal is ``c - d`` for ``dist <= c`` and ``d - c`` for
``dist >= c`` (negated: minus that), a conjunction the min, ``F`` the max over its window,
``G`` the min, ``U`` the max over ``t1`` in the window of ``min(right(t1), min of left on
[0, t1])``; windows hold the samples within 1e-9 s of ``[a, b]``. Activation is the
switching rule of METHOD.md §3, redone here: the F and U tasks in order of deadline, the
first at t = 0, each next one at the first sample at or after both its ``a`` and the time
the one before was satisfied (the first sample from its activation on, inside its window,
at which its goal has robustness > 0),. Each row's ``formula`` is the task's own text as
the package prints it (``str(parse(...))``), so a row can be told apart from its neighbours.
"""
import math

from stlcbf_gym.stl import parse

TOL = 1e-9


def literal_text(lit) -> str:
    place, op, c, negated = lit
    body = f"dist({place}) {op} {c!r}"
    return f"!({body})" if negated else f"({body})"


def psi_text(lits) -> str:
    return "(" + " & ".join(literal_text(lit) for lit in lits) + ")" if lits else "true"


def task_text(task) -> str:
    window = f"[{task['a']!r},{task['b']!r}]"
    if task["kind"] == "U":
        return f"({psi_text(task['left'])} U{window} {psi_text(task['right'])})"
    return f"{task['kind']}{window} {psi_text(task['psi'])}"


def text(tasks) -> str:
    """The mission in the scenario syntax, tasks in the given order."""
    return " & ".join(task_text(task) for task in tasks)


def rho_psi(lits, p, places) -> float:
    """Robustness (m) of a conjunction of literals at position p: min of the literals."""
    value = math.inf
    for place, op, c, negated in lits:
        dx, dy = p[0] - places[place][0], p[1] - places[place][1]
        d = math.sqrt(dx * dx + dy * dy)
        h = c - d if op in ("<=", "<") else d - c
        value = min(value, -h if negated else h)
    return value


def _in_window(t, task) -> bool:
    return task["a"] - TOL <= t <= task["b"] + TOL


def _goal(task):
    return task["right"] if task["kind"] == "U" else task["psi"]


def expected(tasks, times, positions, places) -> dict:
    """Rows by name (``phi_<i>``, i the written position), mission robustness and total time."""
    n = len(times)
    goal = [[rho_psi(_goal(task), positions[k], places) for k in range(n)] for task in tasks]
    left = [[rho_psi(task["left"], positions[k], places) for k in range(n)] if task["kind"] == "U" else None
            for task in tasks]
    # robustness at time 0 of each task, from the definition
    rho = []
    for i, task in enumerate(tasks):
        window = [k for k in range(n) if _in_window(times[k], task)]
        if task["kind"] == "F":
            rho.append(max((goal[i][k] for k in window), default=-math.inf))
        elif task["kind"] == "G":
            rho.append(min((goal[i][k] for k in window), default=math.inf))
        else:
            rho.append(max((min(goal[i][k], min(left[i][: k + 1])) for k in window), default=-math.inf))
    # the switching rule
    sequence = sorted((i for i, task in enumerate(tasks) if task["kind"] != "G"), key=lambda i: (tasks[i]["b"], i))
    activated, met = {}, {}
    start = 0.0
    for i in sequence:
        task = tasks[i]
        ks = [k for k in range(n) if times[k] >= start - TOL and (i == sequence[0] or times[k] >= task["a"] - TOL)]
        if not ks:
            break
        activated[i] = times[ks[0]]
        hits = [k for k in ks if _in_window(times[k], task) and goal[i][k] > 0.0]
        if not hits:
            break
        met[i] = start = times[hits[0]]
    rows = {}
    total = 0.0
    for i, task in enumerate(tasks):
        row = {"name": f"phi_{i + 1}", "kind": task["kind"], "formula": str(parse(task_text(task))),
               "window": [task["a"], task["b"]], "satisfied": rho[i] > 0.0}
        finite = rho[i] if math.isfinite(rho[i]) else None
        if task["kind"] == "G":
            row.update(held=rho[i] > 0.0, min_robustness=finite)
        else:
            act, hit = activated.get(i), met.get(i)
            done = hit is not None
            row["activated_at"] = act
            if task["kind"] == "F":
                row["satisfied_at"] = hit
            else:
                until = hit if hit is not None else task["b"]
                held = all(left[i][k] > 0.0 for k in range(n) if times[k] <= until + TOL)
                row.update(right_met_at=hit, left_held=held)
                done = done and held
            row.update(duration=hit - act if done else None, robustness=finite)
            total = total + row["duration"] if total is not None and done else None
        rows[row["name"]] = row
    return {"rows": rows, "robustness": min(rho), "total_time": total}


def assert_rows_match(got: list, want: dict, tol: float = 1e-12) -> None:
    """``got`` (report rows in order) has exactly the rows of ``want`` (by name), in written order."""
    assert [row["name"] for row in got] == list(want), "rows are not the tasks in written order"
    for row in got:
        ref = want[row["name"]]
        assert set(row) == set(ref), (row, ref)
        for key, value in ref.items():
            if isinstance(value, float) and key in ("robustness", "min_robustness"):
                assert row[key] is not None and abs(row[key] - value) <= tol, (key, row, ref)
            else:
                assert row[key] == value, (key, row, ref)
