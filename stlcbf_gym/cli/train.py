"""``stlcbf-train`` (``agents/train_ppo.py``): train PPO (stable-baselines3) on the station,
under the CBF-STL shield or without it.

    stlcbf-train --config configs/ppo.yaml [--seed S] [--no-shield] [--resume]
    stlcbf-train --config configs/ppo_vector.yaml     # the batched vector env, 64 envs
    stlcbf-train --config configs/ppo.yaml --num-envs 256   # vector env, 256 envs x n_steps

``--config`` is a path; one that does not exist as ``NAME.yaml`` or ``configs/NAME.yaml`` is
the shipped config of that name in ``stlcbf_gym.CONFIG_DIR`` (``python -c "import
stlcbf_gym; print(stlcbf_gym.CONFIG_DIR)"``), so the commands above work outside a checkout
(:func:`stlcbf_gym.cli.resolve_config`).

Everything goes to ``runs/<name>/`` (``--runs-dir``; ``<name>`` from the config or
``--name``):

* ``config.yaml``: the exact config used (overrides applied), ``scenario.yaml``: a copy
  of the scenario file it names;
* ``checkpoints/ckpt_<steps>_steps.zip`` + ``..._vecnormalize.pkl`` every
  ``checkpoint_every`` env steps, each written atomically, and ``checkpoints/latest.json``
  naming the last complete pair;
* ``final_model.zip`` + ``final_model_vecnormalize.pkl`` (observation normalisation);
* ``tb/``: tensorboard logs (SB3's ``train/``, ``rollout/`` and this package's
  ``mission/``, ``shield/``, ``safety/``, ``reward/`` scalars per rollout);
* ``training_curves.png`` (intervention fraction, satisfaction, mission time, cost per
  rollout, from the tensorboard data) and ``train_stats.json`` (steps, wall time, fps).

``--no-shield`` without ``--name`` names the run ``<name>_noshield``. A config value that a
flag makes invalid (``--n-envs 1`` against ``ppo.batch_size``) is refused naming the flag.
Training runs whole rollouts of ``ppo.n_steps * n_envs`` steps, so it ends at the first
multiple of that at or above ``total_timesteps``; the first line printed says where, and
why when that is more. ``--resume``
continues from ``checkpoints/latest.json`` with the run's saved config (the step count
goes on; ``--total-timesteps`` may raise the target); a ``--config`` given with it must be
the config the run was started from (compared field by field, with the flags the run
was started with, recorded in ``source.json``), else it is refused. ``--seed`` fixes PPO's, torch's and
the envs' seeds: the same command repeats a run on the same machine (``vec_env: dummy``,
``subproc`` and ``vector`` alike: the envs are stepped in lock-step, each from its own seeds;
tested with ``dummy``). A resumed run is not
bit-identical to an uninterrupted one: the envs' seed sequence restarts at an offset that
depends on the step count, and the random generators' states are not in a checkpoint.
Ctrl-C saves a checkpoint and stops.

Warning: a model zip (and the VecNormalize pickle) can run code when loaded: load only
files you trust (your own runs, the shipped ``models/``). ``--resume`` reads only files
inside ``runs/<name>/`` (paths resolved, symlinks too), whatever ``latest.json`` says, and
refuses a damaged ``latest.json`` or checkpoint by name (:func:`stlcbf_gym.rl.latest_checkpoint`).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import yaml

from ..atomic import atomic_write, write_json
from ..config_files import read_yaml_mapping
from ..names import is_safe_name
from ..rl import (MAX_VECTOR_ENVS, RUN_NAME_RULE, AtomicCheckpointCallback, CheckpointError, ConfigError,
                           MissionStatsCallback, latest_checkpoint, load_checkpoint, load_train_config, make_vec,
                           new_model, plot_training_curves, save_model, save_vecnormalize, vecnormalize_path)
from . import ConfigNotFound, resolve_config

RUN_FILES = ("config.yaml", "final_model.zip", "checkpoints")
#: the config's top-level fields that a flag may set (--name, --seed, --total-timesteps, --n-envs,
#: --num-envs, --shield/--no-shield)
FLAG_FIELDS = ("name", "seed", "total_timesteps", "n_envs", "vec_env", "shield")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Train PPO (stable-baselines3) on the station, under the "
                                     "CBF-STL shield or without it.")
    parser.add_argument("--config", type=Path,
                        help="training config YAML (e.g. configs/ppo.yaml; NAME.yaml or configs/NAME.yaml that "
                             "is not here: the shipped file of that name); with --resume it must match the run's "
                             "saved config")
    parser.add_argument("--name", help="run name (default: the config's 'name')")
    parser.add_argument("--runs-dir", type=Path, default=Path("runs"), help="parent folder of the run (default runs/)")
    parser.add_argument("--seed", type=int, help="seed (>= 0); overrides the config's")
    parser.add_argument("--total-timesteps", type=int,
                        help="env steps in all (>= 1); overrides the config's. Training runs whole rollouts "
                             "(ppo.n_steps * n_envs steps each), so it ends at the first multiple at or above this")
    envs = parser.add_mutually_exclusive_group()
    envs.add_argument("--n-envs", type=int, help="parallel envs (>= 1); overrides the config's")
    envs.add_argument("--num-envs", type=int, metavar="N",
                      help=f"train on the batched vector env with N sub-envs (1..{MAX_VECTOR_ENVS}): sets "
                           f"vec_env: vector and n_envs: N (ppo.n_steps stays per env)")
    shield = parser.add_mutually_exclusive_group()
    shield.add_argument("--shield", dest="shield", action="store_true", default=None,
                        help="train under the shield (the config's default)")
    shield.add_argument("--no-shield", dest="shield", action="store_false", help="train without the shield (baseline)")
    parser.add_argument("--resume", action="store_true", help="continue runs/<name>/ from its last checkpoint")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar (shown in a terminal)")
    args = parser.parse_args(argv)
    if args.seed is not None and args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if args.total_timesteps is not None and args.total_timesteps < 1:
        parser.error(f"--total-timesteps must be >= 1, got {args.total_timesteps}")
    if args.n_envs is not None and args.n_envs < 1:
        parser.error(f"--n-envs must be >= 1, got {args.n_envs}")
    if args.num_envs is not None and not 1 <= args.num_envs <= MAX_VECTOR_ENVS:
        parser.error(f"--num-envs must lie in [1, {MAX_VECTOR_ENVS}], got {args.num_envs}")
    if args.name is not None and not is_safe_name(args.name):
        parser.error(f"--name {RUN_NAME_RULE}, got {args.name!r}")
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other")
    if not args.resume and args.config is None:
        parser.error("--config is required (or --resume --name NAME)")
    if args.resume and args.config is None and args.name is None:
        parser.error("--resume needs --name NAME or --config (to find runs/<name>/)")
    if args.resume and (args.seed is not None or args.n_envs is not None or args.num_envs is not None
                        or args.shield is not None):
        parser.error("--resume continues the saved config: --seed, --n-envs, --num-envs and --shield/--no-shield "
                     "cannot change")
    return args


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """Run the training command line; returns the exit status (0 done, 2 bad input, 130 interrupted)."""
    args = parse_args(argv)
    if args.config is not None:
        try:
            args.config = resolve_config(args.config)  # as given, or the shipped file of that name
        except ConfigNotFound as err:
            return _fail(str(err))
    overrides = {"seed": args.seed, "total_timesteps": args.total_timesteps, "n_envs": args.n_envs,
                 "shield": args.shield, "name": args.name}
    if args.num_envs is not None:
        overrides.update(vec_env="vector", n_envs=args.num_envs)
    # -------------------------------------------------------- config and run folder
    if args.runs_dir.exists() and not args.runs_dir.is_dir():
        return _fail(f"--runs-dir {args.runs_dir} is not a folder")
    try:
        if args.resume:
            name = args.name
            if name is None:
                name = load_train_config(args.config)[0].name
            run = args.runs_dir / name
            if not (run / "config.yaml").is_file():
                return _fail(f"--resume: {run} holds no config.yaml (no run to resume)")
            config, scenario_path = load_train_config(run / "config.yaml", total_timesteps=args.total_timesteps)
            if args.config is not None:
                differs = _differs_from_saved(args.config, run)
                if differs:
                    return _fail(differs)
            checkpoint = latest_checkpoint(run / "checkpoints", root=run)
            existing = ()  # a resumed run deletes nothing
            if checkpoint is None:
                return _fail(f"--resume: {run / 'checkpoints'} holds no complete checkpoint (latest.json)")
        else:
            if args.shield is False and args.name is None:  # keep the baseline apart from the shielded run
                overrides["name"] = load_train_config(args.config)[0].name + "_noshield"
            config, scenario_path = _load_with_flags(args, overrides)
            run = args.runs_dir / config.name
            existing = [f for f in RUN_FILES if (run / f).exists()]
            if existing and not args.overwrite:
                return _fail(f"{run} already holds {', '.join(existing)}; pass --resume to continue it or "
                             f"--overwrite to replace it")
            checkpoint = None
    except (ConfigError, CheckpointError) as err:
        return _fail(str(err))
    if checkpoint is not None and checkpoint["num_timesteps"] >= config.total_timesteps:
        return _fail(f"--resume: the last checkpoint is at {checkpoint['num_timesteps']} steps, not below "
                     f"total_timesteps = {config.total_timesteps}; pass a larger --total-timesteps")

    import torch
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(1)  # small MLP: one thread is fastest, and leaves the cores to the envs
    if not args.resume:
        if existing and args.overwrite:  # only a folder that holds a run is ever deleted
            shutil.rmtree(run)
        run.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(scenario_path, run / "scenario.yaml")
        saved = config.model_dump(mode="json")
        saved["scenario"] = "scenario.yaml"  # relative to the run folder
        text = f"# the exact config of this run (from {args.config}; scenario copied to scenario.yaml)\n"
        text += yaml.safe_dump(saved, sort_keys=False)
        write_json({"config": str(Path(args.config).resolve()), "scenario": str(scenario_path),
                    "overrides": {k: v for k, v in overrides.items() if v is not None}},  # for --resume --config
                   run / "source.json")
        atomic_write(run / "config.yaml", lambda tmp: Path(tmp).write_text(text))

    # --------------------------------------------------------------- env and model
    start_steps = checkpoint["num_timesteps"] if checkpoint else 0
    venv = make_vec(config, run / "scenario.yaml", seed_offset=config.seed * 7919 + start_steps)
    try:
        if checkpoint is not None:
            try:
                venv, model = load_checkpoint(checkpoint, venv, device=config.ppo.device)
            except CheckpointError as err:
                return _fail(f"--resume: {err}")
        else:
            venv, model = new_model(config, venv)
        model.set_logger(configure(str(run / "tb"), ["tensorboard"]))
        ckpt = AtomicCheckpointCallback(max(config.checkpoint_every // config.n_envs, 1), str(run / "checkpoints"),
                                        name_prefix="ckpt")
        progress = not args.no_progress and sys.stderr.isatty()
        shield = f"shield {config.mode}" if config.shield else "no shield"
        end_steps, rounding = _end_steps(config, start_steps)
        print(f"training {config.name}: {shield}, {config.n_envs} envs ({config.vec_env}), seed {config.seed}, "
              f"{start_steps} -> {end_steps} steps{rounding}; output {run}", flush=True)
        tic = time.perf_counter()
        interrupted = False
        try:
            model.learn(total_timesteps=config.total_timesteps - start_steps, callback=[MissionStatsCallback(), ckpt],
                        reset_num_timesteps=checkpoint is None, progress_bar=progress)
        except KeyboardInterrupt:
            interrupted = True
            print(f"\ninterrupted at {model.num_timesteps} steps: saving a checkpoint", file=sys.stderr)
            ckpt.save_now()
        wall = time.perf_counter() - tic
        done = model.num_timesteps - start_steps
        if not interrupted:
            ckpt.save_now()
            save_model(model, run / "final_model.zip")
            save_vecnormalize(model.get_vec_normalize_env(), vecnormalize_path(run / "final_model.zip"))
    finally:
        try:
            venv.close()
        except (EOFError, BrokenPipeError, ConnectionResetError):  # workers already gone (Ctrl-C reached them too)
            pass

    # --------------------------------------------------------------- stats, curves
    stats_path = run / "train_stats.json"
    history = json.loads(stats_path.read_text())["segments"] if stats_path.is_file() else []
    history.append({"command": " ".join(sys.argv), "start_steps": start_steps, "end_steps": int(model.num_timesteps),
                    "wall_time_s": wall, "fps": done / wall if wall > 0 else None, "interrupted": interrupted})
    write_json({
        "name": config.name, "shield": config.shield, "mode": config.mode if config.shield else None,
        "seed": config.seed, "n_envs": config.n_envs, "vec_env": config.vec_env,
        "num_timesteps": int(model.num_timesteps), "wall_time_s": sum(s["wall_time_s"] for s in history),
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "cpus": _cpus()},
        "segments": history,
    }, stats_path)
    try:
        plot_training_curves(run / "tb", run / "training_curves.png",
                             title=f"{config.name} ({shield}, seed {config.seed})")
    except Exception as err:  # the curves are a convenience: never lose a run over them
        print(f"warning: could not plot the training curves: {err}", file=sys.stderr)
    print(f"{done} steps in {wall:.1f} s ({done / wall:.0f} fps); "
          + ("checkpoint saved" if interrupted else f"wrote {run / 'final_model.zip'}"), flush=True)
    return 130 if interrupted else 0


def _end_steps(config, start_steps: int) -> tuple[int, str]:
    """The step count training ends at, and a note if that is past ``total_timesteps``.

    PPO collects whole rollouts of ``ppo.n_steps`` steps in each of the ``n_envs`` envs and
    stops after the first one that reaches ``total_timesteps``, so it trains
    ``ceil((total - start) / rollout)`` rollouts."""
    rollout = config.ppo.n_steps * config.n_envs
    end = start_steps + -(-(config.total_timesteps - start_steps) // rollout) * rollout
    if end == config.total_timesteps:
        return end, ""
    return end, (f" (total_timesteps {config.total_timesteps} rounded up to whole rollouts of ppo.n_steps * n_envs "
                 f"= {config.ppo.n_steps} * {config.n_envs} = {rollout} steps)")


def _flags(args) -> list[tuple[str, tuple[str, ...]]]:
    """The flags given that override config fields: ``(flag as typed, the fields it sets)``."""
    given = [(f"--seed {args.seed}", ("seed",)) if args.seed is not None else None,
             (f"--total-timesteps {args.total_timesteps}", ("total_timesteps",))
             if args.total_timesteps is not None else None,
             (f"--n-envs {args.n_envs}", ("n_envs",)) if args.n_envs is not None else None,
             (f"--num-envs {args.num_envs}", ("vec_env", "n_envs")) if args.num_envs is not None else None,
             ("--shield" if args.shield else "--no-shield", ("shield",)) if args.shield is not None else None,
             (f"--name {args.name}", ("name",)) if args.name is not None else None]
    return [g for g in given if g is not None]


def _load_with_flags(args, overrides: dict):
    """:func:`load_train_config` of ``--config`` with the flags' ``overrides``. A config that
    is valid by itself but not with the flags is refused naming the flags (the value came
    from the command line, not from the file) and what the file has instead."""
    try:
        return load_train_config(args.config, **overrides)
    except ConfigError as err:
        flags = _flags(args)
        if not flags:
            raise
        try:
            plain, _ = load_train_config(args.config)
        except ConfigError:
            raise err from None  # the file's own fault (its message as validated with the flags)
        fields = list(dict.fromkeys(f for _, fs in flags for f in fs))
        prefix = f"training config {str(args.config)!r}"
        blame = (f"{prefix} with the command line's {', '.join(flag for flag, _ in flags)} (replacing its "
                 + ", ".join(f"{f}: {getattr(plain, f)}" for f in fields) + ")")
        text = str(err)
        raise ConfigError(blame + text[len(prefix):] if text.startswith(prefix) else f"{blame}: {text}") from None


def _flatten(data: dict, prefix: str = "") -> dict:
    """``{"ppo": {"n_steps": 1}}`` as ``{"ppo.n_steps": 1}``."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _differs_from_saved(path: Path, run: Path) -> str | None:
    """Why ``--resume --config PATH`` cannot go on (an error message), or None.

    A resumed run always continues its saved ``config.yaml``; a ``--config`` given with
    ``--resume`` must be the config the run was started from. It is compared field by field
    after validation (not by path: the run may have been started from another folder, and
    a file edited in place keeps its path), with the flags the run was started with applied
    (``source.json``; a run from before they were recorded: the fields a flag sets are not
    compared), ``name`` (the run is found already) and ``total_timesteps`` (``--total-timesteps``
    may raise it) excepted; the scenario file it names is compared with the run's copy by
    its YAML content (comments and layout aside)."""
    saved, _ = load_train_config(run / "config.yaml")
    try:
        started = json.loads((run / "source.json").read_text()).get("overrides")
    except (OSError, ValueError, AttributeError):
        started = None
    if not isinstance(started, dict):
        started = {f: getattr(saved, f) for f in FLAG_FIELDS}
    skip = {"name", "total_timesteps", "scenario"}  # the run was found by name; --total-timesteps may change
    try:
        given, scenario = load_train_config(path, **started)
    except ConfigError as err:  # valid alone but not with the run's flags: it differs beyond them
        given, scenario = load_train_config(path)  # (an invalid file: its own error)
        skip.update(FLAG_FIELDS)
        invalid = err
    else:
        invalid = None
    mine = _flatten(given.model_dump(mode="json", exclude=skip))
    theirs = _flatten(saved.model_dump(mode="json", exclude=skip))
    diffs = [f"{k} ({mine.get(k)} there, {theirs.get(k)} saved)" for k in dict.fromkeys([*theirs, *mine])
             if mine.get(k) != theirs.get(k)]
    if read_yaml_mapping(scenario, "scenario file", ConfigError) != \
            read_yaml_mapping(run / "scenario.yaml", "the run's scenario copy", ConfigError):
        diffs.append(f"scenario ({scenario} differs from the run's copy scenario.yaml)")
    if not diffs:
        return None if invalid is None else str(invalid)
    shown = ", ".join(diffs[:5]) + (f" and {len(diffs) - 5} more" if len(diffs) > 5 else "")
    return (f"--resume continues the run's saved config {run / 'config.yaml'}, and --config {path} is not that "
            f"config (compared field by field with the run's own flags applied): it differs in {shown}. Resume "
            f"without --config (--resume --name {run.name}) to go on as saved, or train {path} as a new run "
            f"(another --name, or --overwrite to replace this one)")


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
