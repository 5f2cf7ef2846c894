"""A non-editable install, used from outside the checkout: the wheel carries the package,
its configs and its command lines.

The wheel is built from a snapshot of the sources (``pyproject.toml``, ``setup.py``,
``README.md``, ``stlcbf_gym/``, ``configs/``) in a temporary folder, offline and without
build isolation, and installed with ``--no-deps`` into a fresh virtual environment whose
dependencies come from this interpreter's site-packages (a ``.pth`` file). Every check
runs from a third folder, so nothing of the checkout is on the path.
"""
import json
import os
import shutil
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

import stlcbf_gym
from stlcbf_gym.cli import COMMANDS

pytestmark = pytest.mark.packaging

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "setup.py", "README.md")
TREES = ("stlcbf_gym", "configs")
TIMEOUT_S = 300

# Run inside the installed environment: where the package and its configs are, and one
# reset and step of every registered id, bare and shielded.
INSIDE = """
import json, sys
import numpy as np
import gymnasium as gym
import stlcbf_gym
from stlcbf_gym import CONFIG_DIR, ENV_IDS, ShieldWrapper
steps = {}
for env_id in ENV_IDS:
    for shielded in (False, True):
        env = gym.make(env_id)
        env = ShieldWrapper(env) if shielded else env
        obs, _ = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
        steps[f"{env_id} shield={shielded}"] = bool(np.all(np.isfinite(obs)) and np.isfinite(reward))
        env.close()
from importlib.metadata import distribution
scripts = {ep.name: ep.value for ep in distribution("stlcbf_gym").entry_points if ep.group == "console_scripts"}
for ep in distribution("stlcbf_gym").entry_points:
    if ep.group == "console_scripts":
        assert callable(ep.load()), ep
print(json.dumps({"package": stlcbf_gym.__file__, "config_dir": str(CONFIG_DIR),
                  "configs": sorted(p.name for p in CONFIG_DIR.glob("*.yaml")), "steps": steps,
                  "scripts": scripts}))
"""


def _run(args, cwd: Path, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> dict:
    """Build the wheel, install it into a fresh venv; the paths (``python``, ``bin``,
    ``wheel``, ``snapshot``, ``elsewhere``)."""
    root = tmp_path_factory.mktemp("packaging")
    snapshot = root / "src"
    snapshot.mkdir()
    for name in SOURCES:
        shutil.copy2(REPO / name, snapshot / name)
    for name in TREES:
        shutil.copytree(REPO / name, snapshot / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    built = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
                  "-w", root / "dist", snapshot], cwd=root)
    assert built.returncode == 0, built.stderr[-3000:]
    (wheel,) = (root / "dist").glob("stlcbf_gym-*.whl")
    venv.create(root / "venv", with_pip=False)
    bin_dir = root / "venv" / ("Scripts" if os.name == "nt" else "bin")
    python = bin_dir / ("python.exe" if os.name == "nt" else "python")
    purelib = _run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=root)
    # the dependencies: this interpreter's site-packages, after the new environment's own
    Path(purelib.stdout.strip(), "test_dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    installed = _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", "-q",
                      wheel], cwd=root)
    assert installed.returncode == 0, installed.stderr[-3000:]
    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    return {"python": python, "bin": bin_dir, "wheel": wheel, "snapshot": snapshot, "elsewhere": elsewhere,
            "venv": root / "venv"}


def test_the_wheel_holds_every_module_and_config(install):
    snapshot = install["snapshot"]
    wanted = {p.relative_to(snapshot).as_posix() for p in (snapshot / "stlcbf_gym").rglob("*.py")}
    wanted |= {f"stlcbf_gym/configs/{p.relative_to(snapshot / 'configs').as_posix()}"
               for p in (snapshot / "configs").rglob("*") if p.is_file() and p.suffix in (".py", ".yaml")}
    with zipfile.ZipFile(install["wheel"]) as wheel:
        names = set(wheel.namelist())
    assert wanted - names == set()
    assert "stlcbf_gym/configs/train_station.yaml" in names  # the mapping, not a top-level configs/
    assert not any(name.startswith("configs/") for name in names)


def test_installed_package_makes_every_env_from_another_folder(install):
    out = _run([install["python"], "-c", INSIDE], cwd=install["elsewhere"])
    assert out.returncode == 0, out.stderr[-3000:]
    found = json.loads(out.stdout.strip().splitlines()[-1])
    site_dir = install["venv"].resolve()
    assert site_dir in Path(found["package"]).resolve().parents  # the installed copy, not the checkout
    assert site_dir in Path(found["config_dir"]).resolve().parents
    assert found["configs"] == sorted(p.name for p in (install["snapshot"] / "configs").glob("*.yaml"))
    assert set(found["steps"]) == {f"{env_id} shield={s}" for env_id in stlcbf_gym.ENV_IDS for s in (False, True)}
    assert all(found["steps"].values()), found["steps"]
    assert found["scripts"] == {f"stlcbf-{name}": f"stlcbf_gym.cli.{module}:main"
                                for name, (module, _) in COMMANDS.items()}


def test_module_help_lists_every_command(install):
    out = _run([install["python"], "-m", "stlcbf_gym", "--help"], cwd=install["elsewhere"])
    assert out.returncode == 0, out.stderr[-3000:]
    for name in COMMANDS:
        assert f"  {name} " in out.stdout and f"stlcbf-{name}" in out.stdout


def test_console_script_help(install):
    out = _run([install["bin"] / "stlcbf-soak", "--help"], cwd=install["elsewhere"])
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("usage: stlcbf-soak") and "--journal" in out.stdout
    out = _run([install["bin"] / "stlcbf-sweep", "--help"], cwd=install["elsewhere"])
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("usage: stlcbf-sweep") and "--address" in out.stdout


def test_a_checkout_on_the_path_without_installing_reads_its_configs(tmp_path):
    """No install at all (``-S``: no site hooks, so no editable finder): the checkout's
    ``configs/`` is the config folder, and the ids make their envs."""
    code = ("import sys; sys.path[:0] = sys.argv[1:]; import gymnasium as gym, stlcbf_gym; "
            "[gym.make(i) for i in stlcbf_gym.ENV_IDS]; print(stlcbf_gym.__file__); print(stlcbf_gym.CONFIG_DIR)")
    out = _run([sys.executable, "-S", "-c", code, REPO, *site.getsitepackages()], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    package, config_dir = out.stdout.strip().splitlines()[-2:]
    assert Path(package).resolve() == REPO / "stlcbf_gym" / "__init__.py"
    assert Path(config_dir).resolve() == REPO / "configs"
