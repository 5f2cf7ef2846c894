"""The batched world (stlcbf_gym.core.world) against the single-robot World and StationEnv (which
share its geometry, stlcbf_gym.core.geometry, with N = 1), and the geometry against references."""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.core.geometry import Polygon, Regions, inside_walls
from stlcbf_gym.core.world import BatchWorld
from stlcbf_gym.world import World

from helpers import minimal_dict

CONFIGS = ["train_station.yaml", "train_station_random.yaml", "example1.yaml"]
SEEDS = [3, 100000, 100017, 41, 7, 12]


def load(config):
    return sg.load_scenario(sg.CONFIG_DIR / config)


def seeded_batch(config, seeds=SEEDS):
    """A batch whose robot i was reset like StationEnv.reset(seed=seeds[i]), and those envs."""
    envs = [sg.StationEnv(sg.CONFIG_DIR / config) for _ in seeds]
    for env, seed in zip(envs, seeds):
        env.reset(seed=seed)
    batch = BatchWorld(envs[0].scenario, len(seeds))
    rngs = [np.random.default_rng(s) for s in seeds]
    batch.reset(np.arange(len(seeds)), rngs)
    return batch, envs, rngs


# ------------------------------------------------------------------ polygons

POLYGONS = [
    [[8.0, 1.0], [32.0, 1.0], [32.0, 4.0], [8.0, 4.0]],  # the station's corridor
    [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]],  # an L (non-convex)
    [[0.3, -1.2], [2.7, 0.4], [-0.9, 2.2]],  # a slanted triangle
]


def segment_distances(v, p):
    """Distance (N,) from points p (N, 2) to the closed polyline through v (E, 2), by projecting
    onto each segment (an independent form: numpy's norm of the foot's offset)."""
    a, b = v, np.roll(v, -1, axis=0)
    d = b - a  # (E, 2)
    s = np.clip(np.einsum("nej,ej->ne", p[:, None] - a, d) / np.einsum("ej,ej->e", d, d), 0.0, 1.0)
    return np.min(np.linalg.norm(p[:, None] - (a + s[..., None] * d), axis=2), axis=1)


@pytest.mark.parametrize("vertices", POLYGONS)
def test_polygon_queries_against_matplotlib_and_segment_distances(vertices, rng):
    """Containment against matplotlib's Path (points off the boundary, where the two
    conventions may differ), distances against projection onto the segments; a point
    (2,) gets the same answers as a row of (N, 2)."""
    from matplotlib.path import Path

    poly = Polygon(vertices)
    v = np.asarray(vertices, dtype=float)
    lo, hi = v.min(axis=0) - 1.0, v.max(axis=0) + 1.0
    p = rng.uniform(lo, hi, (500, 2))
    dist = segment_distances(v, p)
    off = dist > 1e-6
    inside = poly.contains(p)
    np.testing.assert_array_equal(inside[off], Path(v).contains_points(p[off]))
    assert 0 < inside.sum() < len(p)
    np.testing.assert_allclose(poly.boundary_distance(p), dist, rtol=0, atol=1e-12)
    np.testing.assert_allclose(poly.signed_distance(p), np.where(inside, -dist, dist), rtol=0, atol=1e-12)
    mids = (v + np.roll(v, -1, axis=0)) / 2  # on the vertices, on edge midpoints and just off them
    q = np.vstack([v, mids, mids + 1e-9, mids - 1e-9, p[:20]])
    assert poly.contains(q).tolist() == [poly.contains(x) for x in q]
    assert poly.signed_distance(q).tolist() == [poly.signed_distance(x) for x in q]
    np.testing.assert_allclose(poly.boundary_distance(q), segment_distances(v, q), rtol=0, atol=1e-12)


def test_regions_stack_their_polygons_signed_distances(rng):
    polys = [Polygon(v) for v in POLYGONS]
    p = rng.uniform(-2.0, 34.0, (300, 2))
    np.testing.assert_array_equal(Regions(polys).signed_distances(p), [poly.signed_distance(p) for poly in polys])
    assert Regions([]).signed_distances(p).shape == (0, 300)


def test_polygon_hand_values():
    square = Polygon([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    p = np.array([[0.5, 0.5], [0.2, 0.3], [1.5, 0.5], [2.0, 2.0], [-3.0, 4.0]])
    np.testing.assert_array_equal(square.contains(p), [True, True, False, False, False])
    np.testing.assert_allclose(square.signed_distance(p), [-0.5, -0.2, 0.5, np.sqrt(2.0), np.hypot(3.0, 3.0)],
                               atol=1e-15)


# ----------------------------------------------------------------- obstacles


@pytest.mark.parametrize("config", CONFIGS)
def test_obstacles_agree_with_single_world_at_each_robots_time(config, rng):
    batch, envs, _ = seeded_batch(config)
    for _ in range(40):
        t = rng.uniform(0.0, 80.0, len(envs))
        t[0] = 0.0
        pos, vel, radii = batch.obstacles(t)
        for i, env in enumerate(envs):
            p1, v1, r1 = env.world.obstacles(float(t[i]))
            np.testing.assert_array_equal(pos[i], p1)
            np.testing.assert_array_equal(vel[i], v1)
            np.testing.assert_array_equal(radii[i], r1)
    # a subset, with its own times
    idx = np.array([4, 1])
    pos, vel, radii = batch.obstacles(np.array([3.25, 17.5]), idx)
    for j, i in enumerate(idx):
        p1, v1, r1 = envs[i].world.obstacles([3.25, 17.5][j])
        np.testing.assert_array_equal(pos[j], p1)
        np.testing.assert_array_equal(vel[j], v1)
        np.testing.assert_array_equal(radii[j], r1)


def test_rose_curve_hand_value():
    """One person, c = (10, 8), a = 1, k = 2, w = 0.5, phase 0.3: p(t) = c + a cos(ks) (cos s, sin s), s = w t + phase."""
    sc = sg.Scenario.from_dict(minimal_dict(obstacles={"moving": [
        {"center": [10.0, 8.0], "amplitude": 1.0, "petals": 2.0, "angular_speed": 0.5, "phase": 0.3, "radius": 0.3}]},
        map={"x": [0.0, 20.0], "y": [0.0, 12.0]}))
    batch = BatchWorld(sc, 2)
    t = np.array([0.0, 4.0])
    s = 0.5 * t + 0.3
    pos, vel, _ = batch.obstacles(t)
    want = np.column_stack([10.0 + np.cos(2 * s) * np.cos(s), 8.0 + np.cos(2 * s) * np.sin(s)])
    np.testing.assert_allclose(pos[:, 0], want, atol=1e-14)
    h = 1e-6  # the velocity is the time derivative
    vel = vel[:, 0].copy()  # the arrays are reused buffers
    ahead = batch.obstacles(t + h)[0][:, 0].copy()
    np.testing.assert_allclose(vel, (ahead - batch.obstacles(t - h)[0][:, 0]) / (2 * h), atol=1e-8)


# ------------------------------------------------------------------- layouts


@pytest.mark.parametrize("config", CONFIGS)
def test_layouts_and_starts_agree_with_station_env_reset(config):
    batch, envs, rngs = seeded_batch(config)
    starts = batch.start_states(np.arange(len(envs)), rngs)
    for i, env in enumerate(envs):
        w = env.world
        np.testing.assert_array_equal(batch.static_centers[i], w.static_centers)
        np.testing.assert_array_equal(batch.radii[i], w.radii)
        for name in ("mov_center", "mov_amp", "mov_k", "mov_w", "mov_phase"):
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(w, name))
        assert batch.max_obstacle_speed[i] == w.max_obstacle_speed()
        np.testing.assert_array_equal(starts[i], env.state)
    if envs[0].scenario.obstacles.placement == "random":  # each robot has its own layout
        assert len({tuple(c.ravel()) for c in batch.mov_center}) == len(envs)


def test_reset_of_some_robots_leaves_the_others():
    batch, envs, _ = seeded_batch("train_station_random.yaml")
    before = batch.mov_center.copy()
    batch.reset(np.array([False, True, False, False, True, False]), [np.random.default_rng(s) for s in (55, 56)])
    np.testing.assert_array_equal(batch.mov_center[[0, 2, 3, 5]], before[[0, 2, 3, 5]])
    assert not np.array_equal(batch.mov_center[1], before[1])
    np.testing.assert_array_equal(batch.mov_center[4], World.from_scenario(batch.scenario, np.random.default_rng(56)).mov_center)
    # answers about the old layouts are not kept
    t = np.full(6, 2.0)
    np.testing.assert_array_equal(batch.obstacles(t)[0][1], World.from_scenario(
        batch.scenario, np.random.default_rng(55)).obstacles(2.0)[0])


def test_world_of_one_robot_and_set_from_worlds_round_trip():
    batch, envs, _ = seeded_batch("train_station_random.yaml")
    other = BatchWorld(batch.scenario, 3)
    other.set_from_worlds(np.array([2, 0]), [batch.world(5), batch.world(1)])
    t = np.array([9.5, 0.0, 9.5])
    for i, source in ((2, 5), (0, 1)):
        w = other.world(i)
        np.testing.assert_array_equal(w.obstacles(9.5)[0], envs[source].world.obstacles(9.5)[0])
        np.testing.assert_array_equal(other.obstacles(t)[0][i], envs[source].world.obstacles(9.5)[0])
        assert w.moving_obstacles == envs[source].world.moving_obstacles


# ---------------------------------------------------------------------- zones


def probe_points(batch, rng, t):
    """Points (N, 2) per probe: uniform over the map, in and around the zone edges, near people."""
    x0, x1, y0, y1 = batch.map_bounds
    n = batch.n
    probes = [np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])]
    for poly in batch.regions:
        v = poly.vertices
        for k in range(len(v)):
            a, b = v[k], v[(k + 1) % len(v)]
            normal = np.array([b[1] - a[1], a[0] - b[0]]) / np.hypot(*(b - a))
            s = rng.uniform(0, 1, n)[:, None]
            for off in (0.0, 0.03, -0.03, 0.15, -0.15, 0.1, -0.1):  # on the edge, and at the reaches below
                probes.append(a + s * (b - a) + off * normal)
        probes.append(np.repeat(v[:1], n, axis=0))
    if batch.n_obstacles:
        pos = batch.obstacles(t)[0]
        j = rng.integers(0, batch.n_obstacles, n)
        for r in (0.0, 0.5, batch.crowd_radius, batch.crowd_radius + 0.1, batch.crowd_radius + 0.2):
            ang = rng.uniform(0, 2 * np.pi, n)
            probes.append(pos[np.arange(n), j] + r * np.column_stack([np.cos(ang), np.sin(ang)]))
    return probes


@pytest.mark.parametrize("config", CONFIGS)
def test_speed_limit_agrees_with_single_world(config, rng):
    batch, envs, _ = seeded_batch(config)
    n = batch.n
    seen = set()
    for _ in range(6):
        t = rng.uniform(0.0, 60.0, n)
        for p in probe_points(batch, rng, t):
            for reach, obstacle_reach in ((0.0, 0.0), (0.15, 0.0), (0.03, 0.05), (0.1, 0.1)):
                got = batch.speed_limit(p, t, reach, obstacle_reach)
                want = [envs[i].world.speed_limit(p[i], float(t[i]), reach, obstacle_reach) for i in range(n)]
                np.testing.assert_array_equal(got, want)
                seen.update(got.tolist())
            # per-robot reaches
            reach, o_reach = rng.uniform(0.0, 0.2, n), batch.max_obstacle_speed * 0.05
            want = [envs[i].world.speed_limit(p[i], float(t[i]), reach[i], o_reach[i]) for i in range(n)]
            np.testing.assert_array_equal(batch.speed_limit(p, t, reach, o_reach), want)
    sc = envs[0].scenario
    limits = {sc.zones.default_limit} | {r.limit for r in sc.zones.regions} | ({sc.zones.crowd.limit} if sc.zones.crowd else set())
    assert limits <= seen  # every zone was probed


def test_speed_limit_hand_values():
    """The station's corridor [8, 32] x [1, 4] (3 m/s), default 1.5 m/s, kiosk at (12, 9.6) with a 1.5 m crowd (1.05 m/s)."""
    batch = BatchWorld(load("train_station.yaml"), 6)
    p = np.array([[5.0, 15.0], [20.0, 2.5], [12.0, 10.6], [20.0, 3.99], [20.0, 3.9], [12.0, 9.6 + 1.55]])
    t = np.zeros(6)
    np.testing.assert_array_equal(batch.speed_limit(p, t), [1.5, 3.0, 1.05, 3.0, 3.0, 1.5])
    np.testing.assert_array_equal(batch.speed_limit(p, t, reach=0.03), [1.5, 3.0, 1.05, 1.5, 3.0, 1.5])
    np.testing.assert_array_equal(batch.speed_limit(p, t, obstacle_reach=0.1), [1.5, 3.0, 1.05, 3.0, 3.0, 1.05])


# ----------------------------------------------------------- collision checks


@pytest.mark.parametrize("config", CONFIGS)
def test_clearance_and_walls_agree_with_station_env(config, rng):
    batch, envs, _ = seeded_batch(config)
    x0, x1, y0, y1 = batch.map_bounds
    for _ in range(20):
        t = rng.uniform(0.0, 60.0, batch.n)
        for p in probe_points(batch, rng, t) + [np.column_stack([rng.uniform(x0 - 0.5, x0 + 0.5, batch.n),
                                                                   rng.uniform(y1 - 0.5, y1 + 0.5, batch.n)])]:
            clearance = batch.clearance(p, t)
            np.testing.assert_array_equal(clearance, [env._clearance(q, float(ti)) for env, q, ti in zip(envs, p, t)])
            np.testing.assert_array_equal(batch.inside_walls(p), [env._inside_walls(q) for env, q in zip(envs, p)])
            idx = np.array([5, 0])
            np.testing.assert_array_equal(batch.clearance(p[idx], t[idx], idx), clearance[idx])


def test_clearance_hand_value():
    sc = sg.Scenario.from_dict(minimal_dict(obstacles={"static": [{"center": [10.0, 2.0], "radius": 0.5}]}))
    batch = BatchWorld(sc, 2)
    # body radius 0.2: 3 m between centres leaves 3 - 0.5 - 0.2
    np.testing.assert_allclose(batch.clearance(np.array([[10.0, 5.0], [10.3, 2.4]]), np.zeros(2)), [2.3, -0.2], atol=1e-15)
    np.testing.assert_array_equal(batch.inside_walls(np.array([[0.2, 5.0], [0.19, 5.0]])), [True, False])


# ---------------------------------------------------------------- bad input


def test_bad_arguments_are_named():
    batch = BatchWorld(load("train_station_random.yaml"), 4)
    with pytest.raises(ValueError, match="rngs must hold one generator per robot reset: 2 robots, got 1"):
        batch.reset(np.array([0, 1]), [np.random.default_rng(0)])
    with pytest.raises(ValueError, match=r"robot indices must be a 1-d integer array within \[0, 4\)"):
        batch.reset(np.array([4]), [np.random.default_rng(0)])
    with pytest.raises(ValueError, match=r"a robot mask must have shape \(4,\)"):
        batch.reset(np.array([True, False]), [np.random.default_rng(0)])
    with pytest.raises(ValueError, match=r"t must be a scalar or an array of shape \(4,\)"):
        batch.obstacles(np.zeros(3))
    with pytest.raises(ValueError, match="n \\(the number of robots\\) must be an integer >= 1"):
        BatchWorld(batch.scenario, 0)
    fixed = World.from_scenario(load("train_station.yaml"))
    small = World.from_scenario(sg.Scenario.from_dict(minimal_dict()))
    with pytest.raises(ValueError, match="worlds\\[0\\] has 0 static and 0 moving obstacles; this batch has 3 and 3"):
        batch.set_from_worlds(np.array([1]), [small])
    batch.set_from_worlds(np.array([1]), [fixed])  # same counts: accepted
    with pytest.raises(ValueError, match=r"p must have shape \(4, 2\)"):
        batch.speed_limit(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match=r"t must be a scalar or an array of shape \(2,\) \(the time of each robot in index"):
        batch.obstacles(np.zeros(3), np.array([0, 2]))
    np.testing.assert_array_equal(batch.obstacles(1.5, np.array([0, 2]))[0], batch.obstacles(1.5)[0][[0, 2]])


def test_inside_walls_keeps_the_whole_disc_inside_for_a_point_or_rows():
    bounds, L = (0.0, 10.0, -2.0, 3.0), 0.5  # the disc may touch a wall (<=), not cross it
    rows = np.array([[5.0, 0.0], [0.5, -1.5], [9.5, 2.5], [0.49, 0.0], [5.0, 2.51], [10.2, 0.0]])
    expected = [True, True, True, False, False, False]
    assert inside_walls(rows, bounds, L).tolist() == expected
    for point, inside in zip(rows, expected):
        assert bool(inside_walls(point, bounds, L)) is inside
