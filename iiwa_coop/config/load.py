"""Reading a scenario: YAML text, ``--set`` overrides, the schema, the cross-key checks, and
the translation of pydantic's errors into one line per bad key.

:func:`load_scenario` is the one way in: read the file's text, parse it as YAML, apply the
overrides, validate (:func:`parse_scenario`: the schema of :mod:`iiwa_coop.config.schema`,
then :func:`~iiwa_coop.config.checks.check_scenario`). Every step raises
:class:`~iiwa_coop.errors.ConfigError` with one line naming the key, the value and what is
valid; warnings (legal but unusual choices) are returned, never raised.
"""

from __future__ import annotations

import difflib
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from pydantic import BaseModel, ValidationError

from iiwa_coop.arms.plugins import allow_plugins
from iiwa_coop.config.checks import check_scenario
from iiwa_coop.config.schema import (
    FAULT_MODELS,
    NAME_PATTERN,
    ORIENTATION_MODELS,
    TRAJECTORY_MODELS,
    Scenario,
)
from iiwa_coop.errors import ConfigError

if TYPE_CHECKING:
    from pydantic_core import ErrorDetails

MAX_SCENARIO_BYTES = 1 << 20  #: a scenario file is at most 1 MiB
MAX_NESTING = 32  #: sections and lists inside each other, at most
MAX_INT_DIGITS = 4000  #: an integer's digits, at most (Python's own limit is 4300)
_BaseLoader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's C parser if built


class _Loader(_BaseLoader):
    """YAML 1.1 as PyYAML reads it (with libyaml's C parser where PyYAML has it), except that
    ``1e-5`` (no dot) is a number, as in YAML 1.2, and that a mapping must not repeat a key
    and its keys must be text."""

    source = "scenario"

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        """Keys written out must differ; a merge (``<<: {k: 3}``) may give a key that the
        mapping then sets itself, which wins, as YAML has it."""
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self._text_key(key_node)
            line = key_node.start_mark.line + 1
            if key in seen:
                raise ConfigError(
                    f"{self.source} line {line}",
                    key,
                    f"duplicate key: '{key}' is already set at line {seen[key]}; "
                    "write each key once",
                )
            seen[key] = line
        self.flatten_mapping(node)
        for key_node, _ in node.value:
            self._text_key(key_node)
        return super().construct_mapping(node, deep=deep)

    def _text_key(self, key_node: yaml.Node) -> str:
        key = self.construct_object(key_node, deep=True)
        if not isinstance(key, str):
            where = f"{self.source} line {key_node.start_mark.line + 1}"
            raise ConfigError(where, key, "expected a text key (a key name)")
        return key

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        """An integer as YAML 1.2 reads it: ``010`` (YAML 1.1's octal 8) and ``1:30`` (its
        sexagesimal 90) are refused, and so are more than MAX_INT_DIGITS digits."""
        text = str(node.value).replace("_", "")
        self._plain_number(node, text)
        if len(text.lstrip("+-")) > MAX_INT_DIGITS:
            valid = f"expected an integer of at most {MAX_INT_DIGITS} digits"
            raise ConfigError(self._where(node), f"{len(text)} digits", valid)
        return int(super().construct_yaml_int(node))

    def construct_yaml_float(self, node: yaml.ScalarNode) -> float:
        self._plain_number(node, str(node.value))
        return float(super().construct_yaml_float(node))

    def _plain_number(self, node: yaml.ScalarNode, text: str) -> None:
        if ":" in text:
            valid = (
                "expected a plain number: YAML 1.1 reads a:b as sexagesimal (1:30 is 90); "
                "write the number, or quote the text"
            )
            raise ConfigError(self._where(node), node.value, valid)
        if re.fullmatch(r"[-+]?0[0-9]+", text):
            valid = (
                "expected a number without a leading zero: YAML 1.1 reads 010 as octal 8; write 10"
            )
            raise ConfigError(self._where(node), node.value, valid)

    def _where(self, node: yaml.Node) -> str:
        """``scenario line 3``; ``--set seed`` for the one line of an override."""
        if self.source.startswith("--set "):
            return self.source
        return f"{self.source} line {node.start_mark.line + 1}"


_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)
_Loader.add_constructor("tag:yaml.org,2002:float", _Loader.construct_yaml_float)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$"),
    list("-+0123456789."),
)


def load_scenario(
    path: str | os.PathLike[str], overrides: Sequence[str] = ()
) -> tuple[Scenario, list[str]]:
    """Read the file's text, parse it as YAML, apply the overrides, validate. Returns the
    scenario and its warnings. Plug-in modules under the file's folder are allowed
    (:func:`~iiwa_coop.arms.plugins.allow_plugins`)."""
    raw = read_yaml(path)
    allow_plugins(folders=[Path(path).parent])
    for item in overrides:
        apply_override(raw, item)
    return parse_scenario(raw)


def read_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The scenario file as a mapping (not yet validated)."""
    return parse_yaml(read_text(path), str(path))


def read_text(path: str | os.PathLike[str]) -> str:
    """The file's text: an existing UTF-8 file of at most :data:`MAX_SCENARIO_BYTES`."""
    file = Path(path)
    try:
        if not file.is_file():
            raise ConfigError("scenario", str(path), "expected an existing YAML file")
        size = file.stat().st_size
        if size > MAX_SCENARIO_BYTES:
            raise ConfigError(
                "scenario",
                str(path),
                f"expected a file of at most {MAX_SCENARIO_BYTES} bytes (1 MiB); "
                f"this one has {size} bytes",
            )
        return file.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            "scenario", str(path), f"expected a UTF-8 text file ({err.reason})"
        ) from None
    except OSError as err:
        raise ConfigError(
            "scenario", str(path), f"expected a readable file ({err.strerror})"
        ) from None


def parse_yaml(text: str, source: str) -> dict[str, Any]:
    """YAML ``text`` (from ``source``, for messages) as a mapping of keys to values."""
    raw = load_yaml_value(text, source)
    if not isinstance(raw, dict):
        raise ConfigError("scenario", raw, "expected a YAML mapping of keys to values")
    return raw


def load_yaml_value(text: str, source: str) -> Any:
    """One YAML value, bounded: no aliases (``*name``: a few lines of them can stand for
    billions of values), at most :data:`MAX_NESTING` levels, no repeated keys. The text is
    scanned event by event before anything is built from it."""
    if len(text) > MAX_SCENARIO_BYTES:
        raise ConfigError(
            source, f"{len(text)} characters", f"expected at most {MAX_SCENARIO_BYTES} (1 MiB)"
        )
    try:
        _check_events(text, source)
        loader = _Loader(text)
        loader.source = source
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except yaml.YAMLError as err:
        raise _yaml_error(source, err) from None
    except RecursionError:
        raise ConfigError(source, text, f"expected at most {MAX_NESTING} nested levels") from None


def _check_events(text: str, source: str) -> None:
    depth = 0
    for event in yaml.parse(text, Loader=_Loader):
        line = f"{source} line {event.start_mark.line + 1}"
        if isinstance(event, yaml.AliasEvent):
            raise ConfigError(
                line, f"*{event.anchor}", "expected no YAML aliases (*name); write the value out"
            )
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_NESTING:
                raise ConfigError(
                    line, "nested lists or sections", f"expected at most {MAX_NESTING} levels"
                )
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def _yaml_error(path: str, err: yaml.YAMLError) -> ConfigError:
    mark, context = getattr(err, "problem_mark", None), getattr(err, "context_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown line"
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    valid = "expected valid YAML"
    if context is not None and getattr(err, "context", None):
        valid += f" ({err.context} that starts at line {context.line + 1})"
    return ConfigError(f"{path} {where}", problem, valid)


def apply_override(raw: dict[str, Any], item: str) -> None:
    """Apply one ``--set a.b=c`` override in place; ``c`` is parsed as YAML."""
    key, sep, text = item.partition("=")
    if not sep or not key:
        raise ConfigError("--set", item, "expected KEY=VALUE, e.g. controller.k=20")
    value = load_yaml_value(text, f"--set {key}")
    parts = key.split(".")
    node = raw
    for depth, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            where = ".".join(parts[: depth + 1])
            raise ConfigError(f"--set {key}", item, f"{where} is not a section")
        node = child
    node[parts[-1]] = value


def parse_scenario(raw: dict[str, Any]) -> tuple[Scenario, list[str]]:
    """Validate a mapping against the schema, then across keys. Returns the scenario and
    its warnings."""
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as err:
        raise _first_error(err) from None
    return scenario, check_scenario(scenario)


_TAGGED = {
    "trajectory": TRAJECTORY_MODELS,
    "faults": FAULT_MODELS,
    "orientation": ORIENTATION_MODELS,
}
# Keys that were renamed: old key -> (new key, what the new one means).
RENAMED_KEYS = {
    "trajectory.petals": (
        "trajectory.k",
        "the k of r = A cos(k phi), the same number: k = 2 draws four petals, k = 3 three",
    ),
}


def _tags_after(parts: list[str]) -> dict[str, type[BaseModel]]:
    """The discriminated union's models, if ``parts`` ends at a union-typed value."""
    if not parts:
        return {}
    return _TAGGED.get(re.sub(r"\[\d+\]$", "", parts[-1]), {})


def _key_of(loc: tuple[int | str, ...]) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int) and parts:
            parts[-1] += f"[{item}]"
        elif item in _tags_after(parts):
            continue  # the discriminated union's tag is not a key of the file
        else:
            parts.append(str(item))
    return ".".join(parts)


def _section_fields(loc: tuple[int | str, ...]) -> list[str]:
    """The valid keys (as written in the file) of the section that holds ``loc``'s last key."""
    model: Any = Scenario
    names: list[str] = []
    for item in loc[:-1]:
        if isinstance(item, int) and names:
            names[-1] += f"[{item}]"
            continue
        tagged = _tags_after(names)
        if item in tagged:
            model = tagged[item]
            continue
        names.append(str(item))
        if _tags_after(names):
            continue
        field = model.model_fields.get(str(item))
        if field is None:
            return []
        model = _model_in(field.annotation)
    if model is None:
        return []
    return [f.alias or name for name, f in model.model_fields.items()]


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


class _Nothing:
    """What a missing key holds, as its error line shows it: ``got nothing``."""

    def __repr__(self) -> str:
        return "nothing"


NOTHING = _Nothing()


def _first_error(err: ValidationError) -> ConfigError:
    errors = err.errors()
    # A misspelt key also makes its correct spelling missing: report the misspelling.
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    loc, kind = first["loc"], first["type"]
    key = _key_of(loc)
    if kind == "extra_forbidden" and key in RENAMED_KEYS:
        new, meaning = RENAMED_KEYS[key]
        return ConfigError(key, first["input"], f"renamed: write {new} ({meaning})")
    if kind == "extra_forbidden":
        valid = _section_fields(loc)
        close = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        return ConfigError(
            key, first["input"], f"unknown key; {hint}valid keys: {', '.join(valid)}"
        )
    if kind == "missing":
        return ConfigError(key, NOTHING, "this key is required")
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        tags = ", ".join(_tags_after(key.split(".")))
        value = first["input"].get("type") if isinstance(first["input"], dict) else None
        return ConfigError(key + ".type", value, f"expected one of {tags}")
    return ConfigError(key, first["input"], _describe(first))


def _describe(error: ErrorDetails) -> str:
    ctx = error.get("ctx") or {}
    kind = error["type"]
    if kind == "literal_error":
        return f"expected one of {ctx['expected']}"
    if kind == "finite_number":
        return "expected a finite number"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        sign = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<"}.get(kind, "<=")
        return f"expected a number {sign} {next(iter(ctx.values()))}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return "expected a section (a mapping of keys to values)"
    if kind == "list_type":
        return "expected a list"
    if kind == "value_error":  # a section's own check (a BeforeValidator) says what is valid
        return str(ctx.get("error", error["msg"]))
    if kind == "string_pattern_mismatch" and ctx.get("pattern") == NAME_PATTERN:
        return (
            "expected letters, digits, '_', '.' and '-' only (no spaces): it names the run folder"
        )
    return "expected " + error["msg"].removeprefix("Input should be ").removeprefix("Value ")


def scenario_to_yaml(s: Scenario) -> str:
    """The resolved scenario, as it ran, in the file format (defaults filled in)."""
    resolved = s.model_dump(mode="json", by_alias=True) | {"settle_time": s.settle_time_s}
    return yaml.safe_dump(resolved, sort_keys=False)
