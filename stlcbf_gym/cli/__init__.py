"""The package's command lines, one module each, each with ``main(argv=None) -> int`` (the
exit status). Installed as the console scripts ``stlcbf-<command>`` (``pyproject.toml``)
and run as ``python -m stlcbf_gym <command>``; the scripts under ``agents/`` and
``benchmarks/`` call the same functions.
"""

#: command: (module in this package, what it does). ``stlcbf-bench`` is the shield's
#: per-step benchmark (``make bench``); the vector env's is ``benchmarks/bench_vector.py``.
COMMANDS = {
    "evaluate": ("evaluate", "evaluate a controller on a scenario: Table I, summary.json and figures"),
    "train": ("train", "train PPO (stable-baselines3) under the shield or without it"),
    "soak": ("soak", "many shielded episodes on the randomised station, counted by the plant"),
    "bench": ("bench", "time the shield's step, the filter and OSQP's solve on the train station"),
    "sweep": ("sweep", "sweep the filter's parameters, dt and PPO against mission time on Ray Tune"),
}
