"""The Ray backend on a real local cluster: a head node on 127.0.0.1 with two worker
processes, started here and shut down afterwards (no mocks).

Checked: importing the package does not import Ray; 20 episodes on Ray equal the local
pool's episode for episode (the summary too, apart from timing fields and the backend
name); a worker killed with ``kill -9`` mid-run has its episodes rerun, none lost and
none counted twice (evaluate, and the soak, whose journal would show an episode twice);
Ctrl-C keeps the finished episodes, exits 130 (five times in a row: the driver must not
abort) and leaves no task running once the command line has exited;
the soak's journal is written and resumed through Ray; a sweep on Ray Tune resumes after
Ctrl-C from its trials' checkpoints, matches evaluate, and reruns nothing once finished.
"""
import csv
import io
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parent.parent
EVALUATE = ROOT / "agents" / "evaluate.py"
TIMING_KEYS = ("filter_time_us",)  # wall-clock figures: differ run to run on any backend
TASK_TITLE = "ray::_run_job"  # a Ray worker's process title while it runs one of our tasks
#: Example 1 cut to a 4 s mission at dt = 0.05 s (80 steps an episode), so the tests stay short.
SHORT_EXAMPLE1 = """
name: example1_short
dt: 0.05
horizon: 4.0
map: {x: [0.0, 20.0], y: [0.0, 6.0]}
robot: {start_place: start}
places: {start: [1.5, 3.0], goal: [18.5, 3.0]}
formula: F[0,4](dist(goal) <= 0.2)
zones:
  default_limit: 2.5
  regions:
    - {name: slow_stretch, polygon: [[17.0, 0.0], [20.0, 0.0], [20.0, 6.0], [17.0, 6.0]], limit: 1.5}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _accepts(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1.0)
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def cluster():
    """A Ray head on 127.0.0.1 with 2 CPUs (two worker processes), token-authenticated;
    yields ``(address, env)`` (the environment a driver needs to join it)."""
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN=secrets.token_hex(32))
    head = subprocess.Popen(
        [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
         "--port", str(port), "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats",
         "--temp-dir", temp, "--ray-client-server-port", str(_free_port())],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not _accepts(port):
            assert head.poll() is None, "ray start exited"
            assert time.monotonic() < deadline, "the Ray head did not come up in 120 s"
            time.sleep(0.5)
        yield f"127.0.0.1:{port}", env
    finally:
        started = [psutil.Process(head.pid), *psutil.Process(head.pid).children(recursive=True)] \
            if head.poll() is None else []
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pass
        for proc in started:  # those ``ray start`` did not take down with it, by id
            try:
                if proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE:
                    proc.kill()
            except psutil.NoSuchProcess:
                pass
        shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("ray") / "example1_short.yaml"
    path.write_text(SHORT_EXAMPLE1)
    return path


def _evaluate_cmd(scenario_file, out, *extra, episodes=20):
    return [sys.executable, str(EVALUATE), "--config", str(scenario_file), "--controller", "random",
            "--episodes", str(episodes), "--workers", "2", "--out", str(out), "--overwrite", *extra]


def _comparable(summary: dict) -> dict:
    """The summary without its wall-clock figures and the backend's name."""
    drop = {"backend", *TIMING_KEYS}
    out = {k: v for k, v in summary.items() if k not in drop}
    out["per_episode"] = [{k: v for k, v in e.items() if k not in drop} for e in summary["per_episode"]]
    return out


@pytest.fixture(scope="module")
def local_summary(scenario_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    done = subprocess.run(_evaluate_cmd(scenario_file, out, "--no-progress"), cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def test_importing_the_package_does_not_import_ray():
    code = "import stlcbf_gym, stlcbf_gym.backends, sys; assert 'ray' not in sys.modules, 'ray imported'"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_twenty_episodes_on_ray_equal_the_local_pool(cluster, scenario_file, local_summary, tmp_path):
    address, env = cluster
    out = tmp_path / "run"
    done = subprocess.run(_evaluate_cmd(scenario_file, out, "--no-progress", "--backend", "ray", "--address", address),
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["backend"], local_summary["backend"]) == ("ray", "local")
    assert summary["seeds"] == list(range(20)) and summary["episodes"] == 20
    assert len({e["robustness"] for e in summary["per_episode"]}) > 1  # the seeds do give different episodes
    assert _comparable(summary) == _comparable(local_summary)


def _task_processes() -> list:
    found = []
    for proc in psutil.process_iter(["pid", "cmdline"]):
        cmdline = proc.info["cmdline"] or []
        if cmdline and cmdline[0].startswith(TASK_TITLE):
            found.append(proc)
    return found


def test_a_worker_killed_mid_task_has_its_episodes_rerun(cluster, scenario_file, local_summary, tmp_path):
    address, env = cluster
    out = tmp_path / "run"
    cmd = _evaluate_cmd(scenario_file, out, "--no-progress", "--backend", "ray", "--address", address)
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 300
    while killed is None and proc.poll() is None and time.monotonic() < deadline:
        for task in _task_processes():  # a worker running one of the run's tasks right now
            task.send_signal(signal.SIGKILL)
            killed = task.pid
            break
        time.sleep(0.02)
    _, err = proc.communicate(timeout=600)
    assert killed is not None, "no worker was seen running a task"
    assert not psutil.pid_exists(killed) or psutil.Process(killed).status() == psutil.STATUS_ZOMBIE
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == list(range(20))  # each seed once: none lost, none twice
    assert not summary["failed_episodes"] and not summary.get("partial")
    assert _comparable(summary) == _comparable(local_summary)


def _abort_message(log: str) -> str:
    """Ray's own abort line (``Check failed ...``) where there is one, else the log's end."""
    at = log.find("Check failed")
    return log[at:at + 400] if at >= 0 else log[-3000:]


def test_ctrl_c_keeps_the_finished_episodes_and_leaves_no_task_running(cluster, scenario_file, tmp_path):
    """Five Ctrl-Cs in a row: the driver's old ``ray.cancel`` aborted it in about 1 of 4
    (Ray 2.61, module docstring of stlcbf_gym.backends.ray), so five catch it 3 times in 4."""
    address, env = cluster
    for attempt in range(5):
        out = tmp_path / f"run{attempt}"
        log = tmp_path / f"stderr{attempt}.txt"
        with open(log, "w") as stderr:
            proc = subprocess.Popen(_evaluate_cmd(scenario_file, out, "--backend", "ray", "--address", address,
                                                  episodes=400), cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                    stderr=stderr, text=True)
            deadline = time.monotonic() + 300
            while not re.search(r"\b[1-9]\d*/400\b", log.read_text()) and time.monotonic() < deadline:
                assert proc.poll() is None, log.read_text()[-3000:]
                time.sleep(0.05)  # until the progress bar shows a finished episode
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=120)
        assert proc.returncode == 130, f"Ctrl-C {attempt + 1}: {_abort_message(log.read_text())}"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["partial"] is True and 1 <= summary["episodes"] < 400
        assert summary["seeds"] == sorted(set(summary["seeds"]))
        deadline = time.monotonic() + 30
        while _task_processes() and time.monotonic() < deadline:  # the driver's job ended: Ray stopped its tasks
            time.sleep(0.2)
        assert not _task_processes()


def test_the_soak_journal_is_written_and_resumed_through_ray(cluster, tmp_path, monkeypatch):
    from stlcbf_gym import stress
    from stlcbf_gym.backends import make_backend

    address, env = cluster
    monkeypatch.setenv("RAY_AUTH_TOKEN", env["RAY_AUTH_TOKEN"])
    settings = dict(dt=0.05, horizon_scale=0.1, policies=("random", "ram"), seed_start=500)
    journal = tmp_path / "journal.jsonl"
    ray_runner = make_backend("ray", address).run_unordered
    try:
        first = stress.soak(4, workers=2, journal=journal, runner=ray_runner, **settings)
        resumed = stress.soak(8, workers=2, journal=journal, runner=ray_runner, **settings)
    finally:
        ray.shutdown()
    local = stress.soak(8, workers=1, **settings)  # in this process, no journal
    assert first["episodes"] == 4 and not first["partial"]
    lines = [json.loads(line) for line in journal.read_text().splitlines()[1:]]
    assert sorted(e["seed"] for e in lines) == list(range(500, 508))  # each episode journalled once
    assert sorted({e["run"] for e in lines}) == [1, 2]  # the second run added only the last four
    assert [{k: e[k] for k in r} for e, r in zip(resumed["episode_results"], local["episode_results"])] \
        == local["episode_results"]
    assert {k: resumed[k] for k in ("collisions", "steps", "ladder_counts", "per_policy")} \
        == {k: local[k] for k in ("collisions", "steps", "ladder_counts", "per_policy")}


#: A sweep scenario whose goal the nominal controller reaches (6 m within 4 s): mission times exist.
REACHABLE = SHORT_EXAMPLE1.replace("goal: [18.5, 3.0]", "goal: [7.5, 3.0]").replace("name: example1_short",
                                                                                  "name: reach_short")


def test_a_sweep_on_the_cluster_resumes_after_ctrl_c_and_matches_evaluate(cluster, tmp_path):
    address, env = cluster
    episodes = 20  # enough that a trial is still running when Ctrl-C arrives
    (tmp_path / "reach.yaml").write_text(REACHABLE)
    (tmp_path / "sweep.yaml").write_text(f"name: tiny\nscenario: reach.yaml\nepisodes: {episodes}\nseed_start: 0\n"
                                         "checkpoint_every: 1\nsearch:\n  filter.b0: {grid: [0.3, 0.6]}\n")
    cmd = [sys.executable, str(ROOT / "agents" / "sweep.py"), "--config", str(tmp_path / "sweep.yaml"),
           "--out", str(tmp_path / "out"), "--address", address]
    # Ctrl-C once a trial has checkpointed its first episode: exit 130, no table
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not list((tmp_path / "out").rglob("checkpoint_000000")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-3000:]
    assert not (tmp_path / "out" / "results.csv").exists()
    # the same command resumes each trial from a checkpoint it had reported (Tune may not
    # have recorded the very last one when Ctrl-C came: that episode then runs again)
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    reports = sorted((tmp_path / "out" / "tune").rglob("result.json"))
    assert len(reports) == 2
    for path in reports:  # episodes reported: 1..k before Ctrl-C, then j+1..20 from checkpoint j <= k
        counts = [json.loads(line)["episodes"] for line in path.read_text().splitlines()]
        k = next((i for i in range(1, len(counts)) if counts[i] <= counts[i - 1]), len(counts))
        before, after = counts[:k], counts[k:]
        assert before == list(range(1, k + 1)), counts
        if after:
            assert after == list(range(after[0], episodes + 1)) and after[0] <= k + 1, counts
        assert counts[-1] == episodes
    table = (tmp_path / "out" / "results.csv").read_text()
    rows = list(csv.DictReader(io.StringIO(table)))
    assert [float(r["filter.b0"]) for r in rows] == [0.3, 0.6]
    assert (tmp_path / "out" / "mission_time_vs_satisfaction.png").stat().st_size > 0
    # the first trial, independently: evaluate on the scenario file with b0 = 0.3
    (tmp_path / "reach03.yaml").write_text(REACHABLE + "filter: {b0: 0.3}\n")
    done = subprocess.run([sys.executable, str(EVALUATE), "--config", str(tmp_path / "reach03.yaml"), "--episodes",
                           str(episodes), "--workers", "1", "--out", str(tmp_path / "eval"), "--no-progress"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["mean_mission_time"] is not None
    for key in ("satisfaction_rate", "mean_mission_time", "intervention_fraction", "collision_rate"):
        assert float(rows[0][key]) == pytest.approx(summary[key], rel=1e-5), key  # the table prints 6 digits
    for k in (1, 2, 3):
        assert float(rows[0][f"rung{k}_share"]) == pytest.approx(summary["ladder_counts"][str(k)] / summary["steps"],
                                                                 rel=1e-5, abs=1e-12)
    # once more: the finished trials are kept, nothing reruns
    before = [p.read_text() for p in reports]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert [p.read_text() for p in reports] == before
    assert (tmp_path / "out" / "results.csv").read_text() == table


def test_a_killed_worker_s_soak_episodes_are_journalled_once(cluster, tmp_path, monkeypatch):
    """The soak keeps every result the backend yields (a list and the journal), so an
    episode yielded twice would show here (evaluate keys its results by seed)."""
    import threading

    from stlcbf_gym import stress
    from stlcbf_gym.backends import make_backend

    address, env = cluster
    monkeypatch.setenv("RAY_AUTH_TOKEN", env["RAY_AUTH_TOKEN"])
    settings = dict(dt=0.05, horizon_scale=0.2, policies=("random", "flip"), seed_start=700)
    killed, stop = [], threading.Event()

    def kill_one_running_task():
        while not stop.is_set() and not killed:
            for task in _task_processes():
                task.send_signal(signal.SIGKILL)
                killed.append(task.pid)
                break
            time.sleep(0.02)

    killer = threading.Thread(target=kill_one_running_task)
    killer.start()
    try:
        result = stress.soak(20, workers=2, journal=tmp_path / "journal.jsonl",
                             runner=make_backend("ray", address).run_unordered, **settings)
    finally:
        stop.set()
        killer.join()
        ray.shutdown()
    assert killed, "no worker was seen running a task"
    seeds = [e["seed"] for e in result["episode_results"]]
    journalled = [json.loads(line)["seed"] for line in (tmp_path / "journal.jsonl").read_text().splitlines()[1:]]
    assert sorted(seeds) == sorted(journalled) == list(range(700, 720))
    local = stress.soak(20, workers=1, **settings)
    assert [{k: e[k] for k in r} for e, r in zip(result["episode_results"], local["episode_results"])] \
        == local["episode_results"]
