"""The package's command lines, one module each, each with ``main(argv=None) -> int`` (the
exit status). Installed as the console scripts ``stlcbf-<command>`` (``pyproject.toml``)
and run as ``python -m stlcbf_gym <command>``; the scripts under ``agents/`` and
``benchmarks/`` call the same functions.

Every command that takes ``--config`` finds its file with :func:`resolve_config`: the
path as given, or else the shipped file of that name (``stlcbf_gym.CONFIG_DIR``), so
``--config configs/ppo.yaml`` and ``--config ppo.yaml`` work outside a checkout too.
"""
from __future__ import annotations

import sys
from pathlib import Path

#: command: (module in this package, what it does). ``stlcbf-bench`` is the shield's
#: per-step benchmark (``make bench``); the vector env's is ``benchmarks/bench_vector.py``.
COMMANDS = {
    "evaluate": ("evaluate", "evaluate a controller on a scenario: Table I, summary.json and figures"),
    "train": ("train", "train PPO (stable-baselines3) under the shield or without it"),
    "soak": ("soak", "many shielded episodes on the randomised station, counted by the plant"),
    "bench": ("bench", "time the shield's step, the filter and OSQP's solve on the train station"),
    "sweep": ("sweep", "sweep the filter's parameters, dt and PPO against mission time on Ray Tune"),
}

#: The folder name that a shipped config may be given under (``configs/NAME.yaml``, as in
#: a checkout and the README's commands).
SHIPPED_FOLDER = "configs"


class ConfigNotFound(ValueError):
    """A ``--config`` file exists neither as given nor among the shipped configs; the
    message names the flag and both places tried."""


def resolve_config(path, flag: str = "--config") -> Path:
    """The file a command line's ``--config PATH`` names.

    ``PATH`` itself where it exists (any kind of path). Otherwise, if it is ``NAME`` or
    ``configs/NAME`` (relative, as in the README's commands), the shipped file
    ``stlcbf_gym.CONFIG_DIR / NAME`` where that exists, with a note on stderr saying so:
    outside a checkout (``pip install .``) the README's commands then read the configs
    that ship inside the package. Any other path that does not exist is returned as it
    is, for the loader's own "does not exist".

    Raises:
        ConfigNotFound: ``NAME`` or ``configs/NAME`` exists in neither place (both named).
    """
    from .. import CONFIG_DIR

    given = Path(path)
    if given.exists() or given.is_absolute():
        return given
    parts = given.parts
    if not (len(parts) == 1 or (len(parts) == 2 and parts[0] == SHIPPED_FOLDER)) or parts[-1] in (".", ".."):
        return given
    shipped = CONFIG_DIR / parts[-1]
    if shipped.is_file():
        print(f"note: {flag} {path}: not in {Path.cwd()}, using the shipped {shipped}", file=sys.stderr)
        return shipped
    names = sorted(p.name for p in CONFIG_DIR.glob("*.yaml"))
    raise ConfigNotFound(f"{flag} {path} does not exist: tried {given.absolute()} and the shipped configs' "
                         f"{shipped} (shipped: {', '.join(names)})")
