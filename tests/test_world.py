"""Obstacles, speed zones and seeded placement (METHOD.md §6-7)."""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.world import Polygon, World

from helpers import minimal_dict

# ------------------------------------------------------------------- rhodonea


def rose(ob, t):
    s = ob.angular_speed * t + ob.phase
    return np.array(ob.center) + ob.amplitude * np.cos(ob.petals * s) * np.array([np.cos(s), np.sin(s)])


def test_rhodonea_positions_match_formula(station):
    world = World.from_scenario(station)
    movers = station.obstacles.moving
    assert world.n_static == 3 and world.n_moving == 3
    for t in np.linspace(0.0, 60.0, 41):
        pos, vel, radii = world.obstacles(t)
        np.testing.assert_allclose(pos[:3], [o.center for o in station.obstacles.static], atol=0)
        np.testing.assert_allclose(vel[:3], 0.0, atol=0)
        for j, ob in enumerate(movers):
            np.testing.assert_allclose(pos[3 + j], rose(ob, t), atol=1e-12)
        np.testing.assert_allclose(radii, [o.radius for o in station.obstacles.static] + [o.radius for o in movers])


def test_rhodonea_velocity_matches_central_difference(station):
    world = World.from_scenario(station)
    h = 1e-5
    for t in np.linspace(0.3, 55.0, 23):
        vel = world.obstacles(t)[1].copy()
        p_plus = world.obstacles(t + h)[0].copy()
        p_minus = world.obstacles(t - h)[0].copy()
        np.testing.assert_allclose(vel, (p_plus - p_minus) / (2 * h), atol=1e-8)


def test_max_obstacle_speed_bounds_sampled_speed(station):
    world = World.from_scenario(station)
    bound = world.max_obstacle_speed()
    speeds = [np.linalg.norm(world.obstacles(t)[1], axis=1).max() for t in np.linspace(0, 60, 2001)]
    assert max(speeds) <= bound + 1e-12
    # |v|^2 = (a w)^2 (k^2 sin^2 ks + cos^2 ks), so the true peak is |a w| max(k, 1)
    peak = max(abs(o.amplitude * o.angular_speed) * max(o.petals, 1.0) for o in station.obstacles.moving)
    assert max(speeds) == pytest.approx(peak, rel=1e-4)


# -------------------------------------------------------------------- polygon

SQUARE = Polygon([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@pytest.mark.parametrize("p,inside,sd", [
    ((0.5, 0.5), True, -0.5),
    ((0.5, 0.9), True, -0.1),
    ((0.2, 0.3), True, -0.2),
    ((1.5, 0.5), False, 0.5),
    ((0.5, -0.25), False, 0.25),
    ((2.0, 2.0), False, np.sqrt(2.0)),
    ((-3.0, 4.0), False, np.hypot(3.0, 3.0)),
])
def test_unit_square_contains_and_signed_distance(p, inside, sd):
    p = np.array(p)
    assert SQUARE.contains(p) is inside
    assert SQUARE.signed_distance(p) == pytest.approx(sd, abs=1e-12)
    assert SQUARE.boundary_distance(p) == pytest.approx(abs(sd), abs=1e-12)


def test_nonconvex_polygon_contains():
    # an L shape: the notch (1.5, 1.5) is outside
    ell = Polygon([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]])
    assert ell.contains(np.array([0.5, 1.5]))
    assert ell.contains(np.array([1.5, 0.5]))
    assert not ell.contains(np.array([1.5, 1.5]))
    assert ell.signed_distance(np.array([1.5, 1.5])) == pytest.approx(0.5)


# ---------------------------------------------------------------- speed zones


def test_speed_limit_zones(station):
    world = World.from_scenario(station)
    # far from everything: default 1.5
    assert world.speed_limit(np.array([5.0, 15.0]), 0.0) == 1.5
    # inside the corridor [8,32]x[1,4]: 3.0
    assert world.speed_limit(np.array([20.0, 2.5]), 0.0) == 3.0
    # 1.0 m from the kiosk centre (12, 9.6), crowd radius 1.5: 1.05
    assert world.speed_limit(np.array([12.0, 10.6]), 0.0) == 1.05
    # 1.6 m from it and far from the others: default
    assert world.speed_limit(np.array([12.0, 8.0]), 0.0) == 1.5


def test_speed_limit_near_moving_person(station):
    world = World.from_scenario(station)
    ob = station.obstacles.moving[0]
    t = 7.3
    p = rose(ob, t) + np.array([1.2, 0.0])
    assert world.speed_limit(p, t) == 1.05
    far = rose(ob, t) + np.array([0.0, 0.0])
    assert world.speed_limit(far, t) == 1.05


def test_speed_limit_lookahead_at_corridor_edge(station):
    world = World.from_scenario(station)
    reach = 0.03
    # just outside the north edge y = 4 (by 0.01 m, within reach): the lower (default) limit
    assert world.speed_limit(np.array([20.0, 4.01]), 0.0, reach=reach) == 1.5
    # inside but within reach of the edge: may leave the corridor during the step -> default
    assert world.speed_limit(np.array([20.0, 3.99]), 0.0, reach=reach) == 1.5
    # inside and farther than reach from every edge: corridor limit
    assert world.speed_limit(np.array([20.0, 3.9]), 0.0, reach=reach) == 3.0
    # without look-ahead the inside point keeps the corridor limit
    assert world.speed_limit(np.array([20.0, 3.99]), 0.0) == 3.0


def test_speed_limit_lookahead_into_a_slow_region(make_scenario):
    sc = make_scenario(zones={"default_limit": 1.5, "regions": [
        {"name": "slow", "polygon": [[10, 0], [12, 0], [12, 10], [10, 10]], "limit": 0.5}]})
    world = World.from_scenario(sc)
    assert world.speed_limit(np.array([9.95, 5.0]), 0.0) == 1.5
    assert world.speed_limit(np.array([9.95, 5.0]), 0.0, reach=0.1) == 0.5  # may enter the slow zone
    assert world.speed_limit(np.array([11.0, 5.0]), 0.0) == 0.5


def test_speed_limit_crowd_lookahead(station):
    world = World.from_scenario(station)
    p = np.array([12.0, 9.6 + 1.55])  # 1.55 m from the kiosk
    assert world.speed_limit(p, 0.0) == 1.5
    assert world.speed_limit(p, 0.0, reach=0.1) == 1.05
    assert world.speed_limit(p, 0.0, obstacle_reach=0.1) == 1.05


# ------------------------------------------------------------ random placement

RANDOM = {
    "placement": "random",
    "random": {"region": {"x": [1.0, 33.0], "y": [1.0, 17.0]}, "n_static": 3, "n_moving": 3,
               "clearance": 0.5},
}
CORRIDOR = [[8.0, 1.0], [32.0, 1.0], [32.0, 4.0], [8.0, 4.0]]
PLACES = {"charge_pose": [11.0, 6.0], "home_pose": [4.0, 10.0], "platform_1": [29.0, 8.0], "corridor": [20.0, 2.5]}


def random_scenario():
    return sg.Scenario.from_dict(minimal_dict(
        map={"x": [0.0, 34.0], "y": [0.0, 18.0]},
        robot={"start_place": "charge_pose"},
        places=PLACES,
        formula="F[0,10](dist(home_pose) <= 0.2) & F[10,40](dist(platform_1) <= 0.2)",
        zones={"default_limit": 1.5, "crowd": {"radius": 1.5, "limit": 1.05},
               "regions": [{"name": "corridor", "polygon": CORRIDOR, "limit": 3.0}]},
        obstacles=RANDOM,
    ))


def rect_distance(c, x0, x1, y0, y1):
    """Distance from c to the axis-aligned rectangle (0 inside)."""
    dx = max(x0 - c[0], 0.0, c[0] - x1)
    dy = max(y0 - c[1], 0.0, c[1] - y1)
    return np.hypot(dx, dy)


def centres(world):
    return [o.center for o in world.static_obstacles] + [o.center for o in world.moving_obstacles]


def test_random_placement_reproducible_from_seed():
    sc = random_scenario()
    w1 = World.from_scenario(sc, rng=np.random.default_rng(7))
    w2 = World.from_scenario(sc, rng=np.random.default_rng(7))
    w3 = World.from_scenario(sc, rng=np.random.default_rng(8))
    assert w1.n_static == 3 and w1.n_moving == 3
    assert centres(w1) == centres(w2)
    assert w1.moving_obstacles == w2.moving_obstacles
    assert centres(w1) != centres(w3)
    w1.reset(np.random.default_rng(8))
    assert centres(w1) == centres(w3)


@pytest.mark.parametrize("seed", range(8))
def test_random_placement_keeps_clear(seed):
    sc = random_scenario()
    world = World.from_scenario(sc, rng=np.random.default_rng(seed))
    L, clear, crowd = 0.2, 0.5, 1.5
    obs = [(o, 0.0) for o in world.static_obstacles] + [(o, o.amplitude) for o in world.moving_obstacles]
    for ob, amp in obs:
        assert 0.25 <= ob.radius <= 0.35
        assert 1.0 <= ob.center[0] <= 33.0 and 1.0 <= ob.center[1] <= 17.0
        for q in PLACES.values():
            assert np.hypot(ob.center[0] - q[0], ob.center[1] - q[1]) > amp + ob.radius + L + clear
        # never inside the obstacle-free corridor, nor within its crowd radius + clearance
        assert rect_distance(ob.center, 8.0, 32.0, 1.0, 4.0) > amp + ob.radius + crowd + clear
    # the whole sweep of every mover stays clear of every place
    for t in np.linspace(0.0, 60.0, 601):
        pos = world.obstacles(t)[0]
        for j, q in enumerate(PLACES.values()):
            d = np.linalg.norm(pos - np.array(q), axis=1)
            assert np.all(d > world.radii + L + clear)
