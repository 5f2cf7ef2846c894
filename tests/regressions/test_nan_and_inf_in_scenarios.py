"""Regression: scenario numbers accepted ``.nan`` and ``.inf`` (pydantic allows them by
default). ``robot.twist_scale: [.inf, 3, 1]`` or ``robot.start_heading: .nan`` put NaN
into the unshielded robot's state without any error; ``u_max: .inf``, a map side at
``.inf`` or an obstacle centre at ``.nan`` left the filter braking on every step."""
import copy

import pytest

import stlcbf_gym as sg

from helpers import BASE, set_path  # noqa: E402  (tests/ is on sys.path: its conftest)

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("path,value", [
    (("robot", "twist_scale"), [INF, 3.0, 1.0]), (("robot", "start_heading"), NAN), (("robot", "u_max"), INF),
    (("map", "x"), [0.0, INF]), (("obstacles", "static", 0, "center"), [NAN, 9.6]),
    (("obstacles", "moving", 0, "phase"), NAN), (("obstacles", "moving", 0, "angular_speed"), NAN),
    (("zones", "crowd", "radius"), INF), (("horizon",), INF), (("filter", "b0"), NAN),
])
def test_nan_and_inf_are_refused_by_name(path, value):
    data = copy.deepcopy(BASE)
    set_path(data, path, value)
    with pytest.raises(sg.ScenarioError) as err:
        sg.Scenario.from_dict(data)
    msg = str(err.value)
    field = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path).lstrip(".")  # static[0].center
    assert f"field '{field}" in msg and "finite number" in msg
