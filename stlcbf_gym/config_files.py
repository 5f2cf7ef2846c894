"""Reading the YAML files a user writes (scenarios, training configs), with clear errors.

YAML is read with a subclass of ``yaml.SafeLoader`` (no tags that build Python objects)
that also refuses what plain YAML 1.1 reads silently as something else:

* a key given twice in one mapping (plain YAML keeps the last one);
* a base-60 number (``1:00`` reads as 60, ``1:30.5`` as 90.5) and an octal one with a
  leading zero (``010`` reads as 8): YAML 1.2 and people read them otherwise.

Merge keys (``<<: *anchor``, ``<<: [*a, *b]``) work as in YAML: the mapping's own keys
override the merged ones, and among merged mappings the first listed wins.

Every failure raises the caller's error class with the file name and, where YAML knows
it, the line: a missing path, a folder, an unreadable file, a file that is not UTF-8, a
syntax error (a list as a key among them), a nesting too deep to read, an empty file, or
a top level that is not a mapping.
"""
from __future__ import annotations

import difflib
import os
import reprlib
import typing
from pathlib import Path

import yaml
from pydantic import BaseModel, ValidationError

MAX_ERRORS = 20  # lines of one message
_REPR = reprlib.Repr()  # values in messages are shortened (a YAML alias bomb expands to GBs)
_REPR.maxstring = _REPR.maxother = 80
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 6
_REPR.maxlevel = 2


_MERGE_TAG = "tag:yaml.org,2002:merge"
_INT_TAG, _FLOAT_TAG = "tag:yaml.org,2002:int", "tag:yaml.org,2002:float"


class _StrictSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that raises on a key given twice in one mapping and on the
    YAML 1.1 numbers that read as something else, and merges keys by the YAML rules
    (module docstring)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._checked: set[yaml.MappingNode] = set()  # mappings whose own pairs were checked

    def flatten_mapping(self, node):
        """Merge the ``<<`` mappings into ``node``, leaving one pair per key.

        SafeLoader's own merge tells keys apart by the identity of their text, so its
        result depends on string interning (``<<: [*a, *b]`` keeps a's ``x`` but b's
        ``xx``); here keys compare by value. Each mapping's own pairs are checked once,
        before merging rewrites them.
        """
        if node not in self._checked:
            self._checked.add(node)
            self._check_own_pairs(node)
        merged, own = {}, []
        for key_node, value_node in node.value:
            if key_node.tag != _MERGE_TAG:
                if key_node.tag == "tag:yaml.org,2002:value":  # the '=' key, as SafeLoader reads it
                    key_node.tag = "tag:yaml.org,2002:str"
                own.append((key_node, value_node))
                continue
            sources = value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
            for source in sources:
                if not isinstance(source, yaml.MappingNode):
                    raise yaml.constructor.ConstructorError(
                        "while constructing a mapping", node.start_mark,
                        f"expected a mapping or a list of mappings for merging, but found {source.id}",
                        source.start_mark)
                self.flatten_mapping(source)
                for pair in source.value:  # the first listed mapping wins
                    merged.setdefault(self.construct_object(pair[0], deep=True), pair)
        if len(own) < len(node.value):
            for key_node, _ in own:  # the mapping's own keys override the merged ones
                merged.pop(self.construct_object(key_node, deep=True), None)
            node.value = list(merged.values()) + own

    def _check_own_pairs(self, node) -> None:
        """Raise on an unhashable or repeated key, or a misread number, among ``node``'s pairs."""
        seen = set()
        for key_node, value_node in node.value:
            key = "<<" if key_node.tag == _MERGE_TAG else self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:  # a list or mapping as a key (SafeLoader's message)
                raise yaml.constructor.ConstructorError("while constructing a mapping", node.start_mark,
                                                        "found unhashable key", key_node.start_mark) from None
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
            problem = self._misread_number(value_node)
            if problem:
                raise yaml.constructor.ConstructorError(None, None, f"key {key!r}: {problem}", value_node.start_mark)

    def _misread_number(self, node) -> str:
        """Why YAML 1.1 misreads the number ``node`` ('' if it does not)."""
        if not isinstance(node, yaml.ScalarNode) or node.tag not in (_INT_TAG, _FLOAT_TAG):
            return ""
        text = node.value
        digits = text.lstrip("+-").replace("_", "")
        if ":" in text:
            kind = "base-60"
        elif node.tag == _INT_TAG and len(digits) > 1 and digits.isdigit() and digits[0] == "0":
            kind = "octal"
        else:
            return ""
        value = (super().construct_yaml_int if node.tag == _INT_TAG else super().construct_yaml_float)(node)
        return (f"{text} is a YAML 1.1 {kind} number (it reads as {value}): write the number in decimal "
                f"without leading zeros, or quote it if it is text")

    def construct_yaml_int(self, node):
        return self._checked_number(node, super().construct_yaml_int)

    def construct_yaml_float(self, node):
        return self._checked_number(node, super().construct_yaml_float)

    def _checked_number(self, node, construct):
        problem = self._misread_number(node)
        if problem:  # a number outside a mapping's values (in a list, or as a key)
            raise yaml.constructor.ConstructorError(None, None, problem, node.start_mark)
        return construct(node)


_StrictSafeLoader.add_constructor(_INT_TAG, _StrictSafeLoader.construct_yaml_int)
_StrictSafeLoader.add_constructor(_FLOAT_TAG, _StrictSafeLoader.construct_yaml_float)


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
        data = yaml.load(text, Loader=_StrictSafeLoader)  # noqa: S506 (a SafeLoader)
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


def field_path(loc) -> str:
    """A field's path as the messages spell it: names joined by dots, list indices in
    brackets (``zones.regions[0].limit``)."""
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


def _models_in(annotation) -> list[type[BaseModel]]:
    """The pydantic models an annotation can hold (through Optional, Union, list, dict, Annotated)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in typing.get_args(annotation) for m in _models_in(arg)]


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """The field names of the section that ``loc`` (a pydantic error location without its
    last part) points into, starting from ``model``; [] where that cannot be told."""
    models = [model]
    for part in loc:
        if isinstance(part, int):
            continue  # a list index: the same models
        found = [m for m in models if part in m.model_fields]
        if not found:
            found = [m for m in models if part == m.__name__]  # a union member's tag in the location
            if found:
                models = found
                continue
            return []
        models = [sub for m in found for sub in _models_in(m.model_fields[part].annotation)]
    return sorted({name for m in models for name in m.model_fields})


def format_validation_errors(err: ValidationError, model: type[BaseModel] | None = None) -> str:
    """One line per pydantic error: the field, the value given (shortened) and what is allowed.

    With ``model`` (the class that was validated), an unknown key also names the closest
    allowed keys of its section (``did you mean 'stall_escape'?``) or lists them."""
    lines = []
    errors = err.errors()
    for e in errors[:MAX_ERRORS]:
        field = field_path(e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if field and e["type"] == "missing":
            lines.append(f"  field '{field}' is required but missing")
        elif e["loc"][-1:] == ("[key]",):  # a bad mapping key: pydantic's loc holds it mangled
            parent = field_path(e["loc"][:-2])
            lines.append(f"  field '{parent}' has key {_REPR.repr(e['input'])}: {msg}{_yaml_bool_hint(e)}")
        elif field and e["type"] == "extra_forbidden" and model is not None:
            lines.append(f"  field '{field}' = {_REPR.repr(e['input'])}: {msg}"
                         f"{_unknown_key_hint(model, e['loc'])}")
        elif field:
            lines.append(f"  field '{field}' = {_REPR.repr(e['input'])}: {msg}")
        else:
            lines.append(f"  {msg}")
    if len(errors) > MAX_ERRORS:
        lines.append(f"  ... and {len(errors) - MAX_ERRORS} more")
    return "\n".join(lines)


def _unknown_key_hint(model: type[BaseModel], loc: tuple) -> str:
    """`` (did you mean 'x'?)`` for an unknown key at ``loc``, or the allowed keys."""
    allowed = _fields_at(model, tuple(loc[:-1]))
    if not allowed:
        return ""
    close = difflib.get_close_matches(str(loc[-1]), allowed, n=1, cutoff=0.6)
    if close:
        return f" (did you mean '{close[0]}'?)"
    return " (allowed: " + ", ".join(allowed) + ")"
