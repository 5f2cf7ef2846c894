"""Checkpoints: atomic saves of a model and its VecNormalize statistics, and the
``latest.json`` pointer that names the last complete checkpoint (read back safely)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

from pydantic import Field, StrictInt, StrictStr, ValidationError, field_validator

from ..atomic import atomic_write
from ..config_files import format_validation_errors
from ..names import NAME_RULE, is_safe_name
from .config import StrictModel

LATEST = "latest.json"


def save_model(model, path: str | Path) -> None:
    """Save an SB3 model zip atomically."""
    def write(tmp):
        with open(tmp, "wb") as fh:
            model.save(fh)
    atomic_write(path, write)


def save_vecnormalize(vecnorm, path: str | Path) -> None:
    """Save VecNormalize statistics (SB3's pickle) atomically."""
    atomic_write(path, vecnorm.save)


def vecnormalize_path(model_path: str | Path) -> Path:
    """Where the VecNormalize statistics of a model are kept: ``<stem>_vecnormalize.pkl`` beside it."""
    model_path = Path(model_path)
    return model_path.with_name(model_path.stem + "_vecnormalize.pkl")


class CheckpointError(ValueError):
    """A checkpoint is damaged or names a file outside the run folder; the message names the file."""


MAX_POINTER_BYTES = 65_536  # latest.json is a few dozen bytes; anything larger is not one


class CheckpointEntry(StrictModel):
    """``latest.json``: the last complete checkpoint, by file names inside its folder.

    Attributes:
        model: the model zip. num_timesteps: env steps done (>= 0). vecnormalize: the
        VecNormalize statistics' pickle (absent if the run has none).
    """

    model: StrictStr
    num_timesteps: Annotated[StrictInt, Field(ge=0)]
    vecnormalize: StrictStr | None = None

    @field_validator("model", "vecnormalize")
    @classmethod
    def _file_in_folder(cls, name: str | None) -> str | None:
        if name is not None and not is_safe_name(name):
            raise ValueError(f"must be a file name inside the checkpoints folder: {NAME_RULE}")
        return name


def _file_inside(path: Path, root: Path, what: str) -> Path:
    """``path`` resolved (symlinks too); CheckpointError unless it is a regular file inside ``root``."""
    resolved, inside = path.resolve(), root.resolve()
    if not resolved.is_relative_to(inside):
        raise CheckpointError(f"{what} {path} resolves to {resolved}, outside the run folder {inside}: "
                              f"only files inside it are read")
    if not resolved.is_file():
        raise CheckpointError(f"{what} {path} is missing or not a regular file")
    return resolved


def latest_checkpoint(folder: str | Path, root: str | Path | None = None) -> dict | None:
    """The checkpoint that ``folder/latest.json`` names, or None if there is no ``latest.json``.

    Returns ``{"model": Path, "num_timesteps": int}`` and ``"vecnormalize": Path`` if the
    run saved statistics, the paths resolved. ``latest.json`` and every file it names must
    resolve (symlinks too) to a regular file inside ``root`` (default ``folder``, e.g. the
    run folder): a hand-edited pointer cannot make ``--resume`` unpickle a file from elsewhere.

    Raises:
        CheckpointError: ``latest.json`` is torn, not a JSON object, has a missing, extra or
        invalid field, or names a file that is missing or outside ``root``.
    """
    folder = Path(folder)
    root = folder if root is None else Path(root)
    pointer = folder / LATEST
    if not (pointer.exists() or pointer.is_symlink()):
        return None
    pointer = _file_inside(pointer, root, "the checkpoint pointer")
    with open(pointer, "rb") as fh:
        raw = fh.read(MAX_POINTER_BYTES + 1)
    if len(raw) > MAX_POINTER_BYTES:
        raise CheckpointError(f"{pointer} is over {MAX_POINTER_BYTES} bytes: not a checkpoint pointer")
    try:
        data = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise CheckpointError(f"{pointer} is not valid JSON (torn or edited by hand): {err}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{pointer} must hold a JSON object with the fields 'model', 'num_timesteps' "
                              f"and 'vecnormalize', got a {type(data).__name__}")
    try:
        entry = CheckpointEntry.model_validate(data)
    except ValidationError as err:
        raise CheckpointError(f"{pointer}:\n" + format_validation_errors(err)) from None
    checkpoint = {"model": _file_inside(folder / entry.model, root, f"field 'model' of {pointer}:"),
                  "num_timesteps": entry.num_timesteps}
    if entry.vecnormalize is not None:
        checkpoint["vecnormalize"] = _file_inside(folder / entry.vecnormalize, root,
                                                  f"field 'vecnormalize' of {pointer}:")
    return checkpoint


def load_checkpoint(checkpoint: dict, venv, device: str = "cpu"):
    """Load a :func:`latest_checkpoint` entry onto ``venv``; return ``(VecNormalize, PPO)``.

    Raises:
        CheckpointError: naming the file, if the statistics are absent, or either file is
        garbage, truncated, of another type or made for other observation/action spaces.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    stats = checkpoint.get("vecnormalize")
    if stats is None:
        raise CheckpointError("the checkpoint has no VecNormalize statistics (field 'vecnormalize' of latest.json)")
    try:
        vecnorm = VecNormalize.load(str(stats), venv)
    except Exception as err:  # noqa: BLE001  a damaged pickle raises any type: name the file
        raise CheckpointError(f"cannot load the VecNormalize statistics {stats}: {type(err).__name__}: {err}") from None
    if not isinstance(vecnorm, VecNormalize):
        raise CheckpointError(f"{stats} holds a {type(vecnorm).__name__}, not VecNormalize statistics")
    try:
        model = PPO.load(checkpoint["model"], env=vecnorm, device=device)
    except Exception as err:  # noqa: BLE001  a corrupt zip raises any type: name the file
        raise CheckpointError(f"cannot load the model {checkpoint['model']}: {type(err).__name__}: {err}") from None
    return vecnorm, model
