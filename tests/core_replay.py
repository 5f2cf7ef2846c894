"""Drive single-robot ReferenceMission (tests/reference_mission.py, the per-robot rules in
plain Python) and ReferenceBarrier objects and one BatchMission/BatchBarrier along the same
trajectories, with the calls SafetyFilter makes per step, and compare every output.

A trajectory is sampled every dt: times (n,) s, positions (n, 2) m, the filter's speed
limit v_max (n,) m/s and the steps at which it took the P_c rung (bool (n,)). Robot i of
the batch runs its trajectories one after another, the first from batch step
``offsets[i]``, so robots are at different times and in different task phases and the
batch masks (``robots``) and resets of a few robots are exercised.
"""
from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np

from stlcbf_gym import StationEnv, load_scenario
from stlcbf_gym.core.barrier import BatchBarrier
from stlcbf_gym.core.mission import BatchMission
from stlcbf_gym.policies import make_policy
from stlcbf_gym.wrappers import ShieldWrapper

from reference_barrier import ReferenceBarrier
from reference_mission import ReferenceMission

TOL = 1e-12


@dataclass
class Trajectory:
    times: np.ndarray
    p: np.ndarray
    v_max: np.ndarray
    p_c_rung: np.ndarray


@functools.lru_cache(maxsize=None)
def shielded_episode(config: str, mode: str, policy: str, seed: int, max_steps: int | None = None) -> Trajectory:
    """A shielded episode of scenario ``config`` under ``policy`` ("zero": u_ref = 0) from
    ``reset(seed=seed)``, cut after ``max_steps`` steps if given. At the last sample (where
    the episode ended) the filter did not run: its v_max is the one before."""
    env = ShieldWrapper(StationEnv(config), mode=mode, timing=False)
    pol = (lambda obs: np.zeros(3, dtype=np.float32)) if policy == "zero" else make_policy(policy, env, seed)
    obs, _ = env.reset(seed=seed)
    base = env.unwrapped
    times, p, v_max, rung = [base.time], [base.state[:2].copy()], [], []
    for _ in itertools.count() if max_steps is None else range(max_steps):
        obs, _, terminated, truncated, info = env.step(pol(obs))
        times.append(base.time)
        p.append(base.state[:2].copy())
        v_max.append(info["safety_filter"]["v_max"])
        rung.append(info["safety_filter"]["ladder"] >= 1)
        if terminated or truncated:
            break
    return Trajectory(np.array(times), np.array(p), np.array(v_max + v_max[-1:]), np.array(rung + [False]))


def scenario_parts(config: str):
    """(formula, places, filter params) of a scenario file."""
    sc = load_scenario(config)
    return sc.stl, {k: np.asarray(v, dtype=float) for k, v in sc.places.items()}, sc.filter


def wandering(places: dict, rng: np.random.Generator, n: int, dt: float) -> Trajectory:
    """A path through random places (and random points) at random speeds, with pauses,
    sampled every dt; v_max piecewise constant in {1.05, 1.5, 3.0} m/s; random P_c rungs."""
    names = list(places)
    p = np.empty((n, 2))
    here = np.asarray(places[names[rng.integers(len(names))]], dtype=float) + rng.normal(scale=0.5, size=2)
    target, speed = here, 0.0
    for k in range(n):
        gap = target - here
        dist = float(np.hypot(*gap))
        if dist < 1e-9:
            target = (np.asarray(places[names[rng.integers(len(names))]], dtype=float)
                      + rng.normal(scale=0.05, size=2) if rng.random() < 0.8 else rng.uniform(0.0, 10.0, 2))
            speed = 0.0 if rng.random() < 0.15 else rng.uniform(0.3, 3.0)
        elif speed == 0.0:
            speed = rng.uniform(0.3, 3.0) if rng.random() < 0.05 else 0.0
        else:
            here = here + gap * min(1.0, speed * dt / dist)
        p[k] = here
    v_max = rng.choice([1.05, 1.5, 3.0], size=n)
    v_max = v_max[np.maximum.accumulate(np.where(rng.random(n) < 0.02, np.arange(n), 0))]
    return Trajectory(np.arange(n) * dt, p, v_max, rng.random(n) < 0.03)


class Single:
    """One robot's ReferenceMission and ReferenceBarrier, called as SafetyFilter.__call__ and _ladder call them."""

    def __init__(self, formula, places, eta, mode, barrier_args):
        self.mission = ReferenceMission(formula, places, eta)
        self.barrier = ReferenceBarrier(mode, eta, *barrier_args)
        self.mode = mode

    def reset(self):
        self.mission.reset()
        self.barrier.reset()
        self.last_v = None

    def step(self, t, p, v):
        activated = self.mission.update(t, p)
        for task in activated:
            self.barrier.build(task, t, p, v)
        if self.last_v is not None and v != self.last_v:
            self.barrier.rebuild_adaptive(self.mission.active_tasks, t, p, v)
        self.last_v = v
        return activated

    def p_c_rung(self, t, p, v):
        active = self.mission.active_tasks
        if self.mode == "adaptive" and any(task.kind == "F" for task in active):
            self.barrier.increment_counter(active)
            self.barrier.rebuild_adaptive(active, t, p, v)


def _events(single: ReferenceMission, name: str) -> np.ndarray:
    return np.array([np.nan if getattr(t, name) is None else getattr(t, name) for t in single.tasks])


def replay(formula, places, eta, queues: list[list[Trajectory]], offsets, mode: str | None,
           barrier_args=(0.5, 0.9, 0.025, 0.5), extra_rungs: float = 0.0, seed: int = 0) -> dict:
    """Replay ``queues[i]`` (robot i's trajectories, run back to back from batch step
    ``offsets[i]``) on single objects and on the batch; assert agreement at every step.

    ``mode`` None checks the mission only. ``extra_rungs``: probability per robot and step
    of a P_c rung besides the recorded ones. Returns counts of what was exercised.
    """
    rng = np.random.default_rng(seed)
    n = len(queues)
    bm = BatchMission(formula, places, eta, n)
    singles = [Single(formula, places, eta, mode or "fixed", barrier_args) for _ in range(n)]
    bb = BatchBarrier(bm, mode, eta, *barrier_args) if mode else None
    T = bm.T
    queue_pos = np.zeros(n, dtype=np.int64)  # which trajectory each robot runs
    local = -np.asarray(offsets, dtype=np.int64)  # sample index within it (< 0: not started)
    last_v = np.full(n, np.nan)
    seen = {"steps": 0, "activations": 0, "chains": 0, "satisfied": 0, "failed": 0, "rungs": 0, "resets": 0,
            "several_active": 0, "at_risk": 0}
    t, p, v = np.zeros(n), np.zeros((n, 2)), np.ones(n)
    for step_no in itertools.count():
        for i in range(n):  # move on to the next trajectory where one ended
            if local[i] >= 0 and queue_pos[i] < len(queues[i]) and local[i] >= len(queues[i][queue_pos[i]].times):
                queue_pos[i] += 1
                local[i] = 0
        alive = (local >= 0) & (queue_pos < np.array([len(q) for q in queues]))
        if not alive.any():
            break
        starting = alive & (local == 0)
        if starting.any():
            bm.reset(np.flatnonzero(starting))
            if bb is not None:
                bb.reset(np.flatnonzero(starting))
            last_v[starting] = np.nan
            for i in np.flatnonzero(starting):
                singles[i].reset()
            seen["resets"] += int(starting.sum())
        rung = np.zeros(n, dtype=bool)
        ending = np.zeros(n, dtype=bool)
        for i in np.flatnonzero(alive):
            tr = queues[i][queue_pos[i]]
            k = local[i]
            ending[i] = k == len(tr.times) - 1
            t[i], p[i], v[i] = tr.times[k], tr.p[k], tr.v_max[k]
            rung[i] = tr.p_c_rung[k] or rng.random() < extra_rungs
        # the filter's order: update, build the activated, rebuild where v_max changed
        activated = bm.update(t, p, None if alive.all() else alive)  # both paths: views and index arrays
        want = np.zeros((n, T), dtype=bool)
        for i in np.flatnonzero(alive):
            for task in singles[i].step(float(t[i]), p[i].copy(), float(v[i])):
                want[i, task.index] = True
        np.testing.assert_array_equal(activated, want, err_msg="activated")
        seen["activations"] += int(want.sum())
        seen["chains"] += int((want[:, ~np.array([task.kind == "G" for task in bm.tasks])].sum(axis=1) >= 2).sum())
        if bb is not None:
            bb.build(activated, t, p, v)
            changed = alive & ~np.isnan(last_v) & (v != last_v)
            bb.rebuild_adaptive(changed, t, p, v)
            last_v[alive] = v[alive]
        check_mission(bm, singles, alive, t, p, tables=bool(ending.any()) or step_no % 20 == 0)
        if bb is not None:
            check_barrier(bb, singles, alive, t, p, v, masked=step_no % 10 == 0)
            rung &= alive
            if mode == "adaptive" and rung.any():  # the ladder's P_c rung on that subset, then its re-evaluation
                has_F = (bm.active & np.array([task.kind == "F" for task in bm.tasks])).any(axis=1)
                bb.increment_counter(rung & has_F)
                bb.rebuild_adaptive(rung & has_F, t, p, v)
                for i in np.flatnonzero(rung):
                    singles[i].p_c_rung(float(t[i]), p[i].copy(), float(v[i]))
                check_barrier(bb, singles, rung, t, p, v, masked=True)
                seen["rungs"] += int(rung.sum())
            seen["at_risk"] += int((bb.at_risk & bm.active).any(axis=1).sum())
        seen["satisfied"] += int((~np.isnan(bm.satisfied_at[ending])).sum())
        seen["failed"] += int((~np.isnan(bm.failed_at[ending])).sum())
        seen["steps"] += int(alive.sum())
        seen["several_active"] += int((bm.active[alive].sum(axis=1) >= 2).sum())
        local += 1
    return seen


class Compare:
    """Collects (name, got, want, tol) and checks them all at once: got == want to tol
    elementwise (inf equal to inf, nan to nan); on a mismatch names the first bad array."""

    def __init__(self):
        self.items = []

    def __call__(self, name: str, got, want, tol: float = 0.0) -> None:
        self.items.append((name, np.asarray(got, dtype=float), np.asarray(want, dtype=float), tol))

    def check(self) -> None:
        got = np.concatenate([g.ravel() for _, g, _, _ in self.items])
        want = np.concatenate([w.ravel() for _, _, w, _ in self.items])
        tol = np.concatenate([np.full(g.size, t) for _, g, _, t in self.items])
        with np.errstate(invalid="ignore"):
            ok = (got == want) | (np.abs(got - want) <= tol) | (np.isnan(got) & np.isnan(want))
        if got.size == want.size and ok.all() and all(g.shape == w.shape for _, g, w, _ in self.items):
            return
        for name, g, w, t in self.items:
            np.testing.assert_equal(g.shape, w.shape, err_msg=name)
            np.testing.assert_allclose(g, w, rtol=0, atol=t, err_msg=name)


def check_mission(bm: BatchMission, singles: list[Single], alive, t, p, tables: bool) -> None:
    """Every mission output of the alive robots equals the reference's (events exactly)."""
    idx = np.flatnonzero(alive)
    ms = [singles[i].mission for i in idx]
    _same = Compare()
    for name in ("activated_at", "satisfied_at", "failed_at"):
        _same(name, getattr(bm, name)[idx], [_events(m, name) for m in ms])
    _same("active", bm.active[idx], [[task.active for task in m.tasks] for m in ms])
    _same("current", bm.current[idx], [-1 if m.current is None else m.current.index for m in ms])
    for name in ("failed", "completed", "decided", "satisfied", "robustness"):
        _same(name, getattr(bm, name)[idx], [getattr(m, name) for m in ms])
    _same("inner_robustness", bm.inner_robustness(p[idx]), [m.inner_robustness(p[i]) for m, i in zip(ms, idx)])
    _same.check()
    if tables:
        for j, i in enumerate(idx):
            assert bm.table(i) == ms[j].table()


def check_barrier(bb: BatchBarrier, singles: list[Single], rows, t, p, v, masked: bool) -> None:
    """b, db/dp, db/dt, b_tasks, the loss and the build state of robots ``rows`` (bool (N,))
    equal the single ReferenceBarrier's, to TOL; with ``masked``, the masked evaluation also
    equals the rows of the full one."""
    idx = np.flatnonzero(rows)
    step = v * 0.05
    got = bb.evaluate(t, p, rows)
    loss = bb.linearisation_loss(t, p, step, rows)
    same = Compare()
    if masked:
        for part, whole in zip(got, bb.evaluate(t, p)):
            same("masked evaluate", part, whole[idx], TOL)
        same("masked loss", loss, bb.linearisation_loss(t, p, step)[idx], TOL)
        for part, whole in zip((*got, loss), bb.evaluate_with_loss(t, p, step, rows)):
            same("evaluate_with_loss", part, whole)
    T = bb.mission.T
    want = [np.empty(len(idx)), np.empty((len(idx), 2)), np.empty(len(idx)), np.full((len(idx), T), np.inf)]
    want_loss = np.empty(len(idx))
    state = np.zeros((7, len(idx), T))  # t_k, t_star, gamma_0, gamma_inf, slope, P_c, at_risk
    for j, i in enumerate(idx):
        mission, barrier = singles[i].mission, singles[i].barrier
        active = mission.active_tasks
        ti, pi = float(t[i]), p[i].copy()
        want[0][j], want[1][j], want[2][j], bt = barrier.evaluate(active, ti, pi)
        want[3][j, [task.index for task in active]] = bt
        want_loss[j] = barrier.linearisation_loss(active, ti, pi, float(step[i]))
        for l, tb in barrier.barriers.items():
            state[:, j, l] = tb.t_k, tb.t_star, tb.gamma_0, tb.gamma_inf, tb.slope, tb.P_c, tb.at_risk
    for name, part, w in zip(("b", "db_dp", "db_dt", "b_tasks"), got, want):
        same(name, part, w, TOL)
    same("linearisation_loss", loss, want_loss, TOL)
    for k, name in enumerate(("t_k", "t_star", "gamma_0", "gamma_inf", "slope")):
        same(name, getattr(bb, name)[idx], state[k], TOL)
    same("P_c", bb.P_c[idx], state[5])
    same("at_risk", bb.at_risk[idx], state[6])
    same.check()
