"""Reading the YAML files a user writes (scenarios, training configs), with clear errors.

YAML is read with a subclass of ``yaml.SafeLoader`` (no tags that build Python objects)
that also refuses duplicate keys, which plain YAML resolves silently, last one wins.
Every failure raises the caller's error class with the file name and, where YAML knows
it, the line: a missing path, a folder, an unreadable file, a file that is not UTF-8, a
syntax error (a list as a key among them), a nesting too deep to read, an empty file, or
a top level that is not a mapping.
"""
from __future__ import annotations

import os
import reprlib
from pathlib import Path

import yaml
from pydantic import ValidationError

MAX_ERRORS = 20  # lines of one message
_REPR = reprlib.Repr()  # values in messages are shortened (a YAML alias bomb expands to GBs)
_REPR.maxstring = _REPR.maxother = 80
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 6
_REPR.maxlevel = 2


class _UniqueKeySafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that raises on a key given twice in one mapping."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    hash(key)
                except TypeError:  # a list or mapping as a key: SafeLoader's own error follows
                    break
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}",
                                                            key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def read_yaml_mapping(path, what: str, error: type[Exception]) -> dict:
    """The top-level mapping of the YAML file ``path``; raise ``error`` naming ``what`` and the file."""
    if not isinstance(path, (str, os.PathLike)):
        raise error(f"{what} must be a path (str or os.PathLike), got {type(path).__name__} {_REPR.repr(path)}")
    path = Path(path)
    label = f"{what} {str(path)!r}"
    if not path.exists():
        raise error(f"{label} does not exist")
    if not path.is_file():
        raise error(f"{label} is not a regular file")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{label} is not UTF-8 text (byte {err.start}: {err.object[err.start:err.start + 1]!r})") from None
    except OSError as err:
        raise error(f"{label} cannot be read: {err.strerror or err}") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeySafeLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err)
        raise error(f"{label}: YAML syntax error{where}: {problem}") from None
    except RecursionError:
        raise error(f"{label}: nested too deeply to read") from None
    if data is None:
        raise error(f"{label} is empty")
    if not isinstance(data, dict):
        raise error(f"{label}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _yaml_bool_hint(error: dict) -> str:
    """A hint for a boolean where text was expected: YAML 1.1 (PyYAML) reads the bare
    words on/off/yes/no/true/false as booleans, so a place named ``on:`` arrives as True."""
    if isinstance(error["input"], bool) and error["type"] == "string_type":
        return " (YAML reads bare on/off/yes/no/true/false as booleans: quote the name, e.g. 'on')"
    return ""


def format_validation_errors(err: ValidationError) -> str:
    """One line per pydantic error: the field, the value given (shortened) and what is allowed."""
    lines = []
    errors = err.errors()
    for e in errors[:MAX_ERRORS]:
        field = ".".join(str(part) for part in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if field and e["type"] == "missing":
            lines.append(f"  field '{field}' is required but missing")
        elif e["loc"][-1:] == ("[key]",):  # a bad mapping key: pydantic's loc holds it mangled
            parent = ".".join(str(part) for part in e["loc"][:-2])
            lines.append(f"  field '{parent}' has key {_REPR.repr(e['input'])}: {msg}{_yaml_bool_hint(e)}")
        elif field:
            lines.append(f"  field '{field}' = {_REPR.repr(e['input'])}: {msg}")
        else:
            lines.append(f"  {msg}")
    if len(errors) > MAX_ERRORS:
        lines.append(f"  ... and {len(errors) - MAX_ERRORS} more")
    return "\n".join(lines)
