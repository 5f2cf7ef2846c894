"""Regression: on a zone's boundary, with no look-ahead (the env's speed check), the
speed limit was +inf: the point counted as inside the corridor (so not in the default
zone) but not as touching it (so without the corridor's limit). A robot driving exactly
along the corridor's edge y = 4 m was never flagged for speeding. A boundary point now
belongs to both zones and gets the lower limit."""
import numpy as np

from stlcbf_gym import CONFIG_DIR, World, load_scenario
from stlcbf_gym.core.world import BatchWorld


def test_a_boundary_point_gets_the_lower_of_the_two_limits():
    sc = load_scenario(CONFIG_DIR / "train_station.yaml")
    corridor = next(r for r in sc.zones.regions if r.polygon)
    expected = min(corridor.limit, sc.zones.default_limit)  # 1.5 m/s: the hall's, not the corridor's 3.0
    world, batch = World.from_scenario(sc), BatchWorld(sc, 2)
    edge = np.array([[20.0, 4.0], [8.0, 2.0]])  # on the corridor's north edge and on its west edge
    for p in edge:
        assert world.speed_limit(p, 0.0) == expected
    np.testing.assert_array_equal(batch.speed_limit(edge, np.zeros(2)), [expected, expected])
