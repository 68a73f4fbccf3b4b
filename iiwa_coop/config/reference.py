"""The scenario-key reference, ``docs/reference/scenario.md``, made from the schema.

Every key of :class:`~iiwa_coop.config.schema.Scenario` gets one row: its path, its type,
its default, the values the schema accepts and its attribute docstring. Sections with a
``type`` (the trajectory, the orientation parts, the faults) get one table per type. The
page is data only: this module, like the schema, loads neither MuJoCo nor numba.

``python -m iiwa_coop.config.reference`` (from the repository's root) rewrites the page;
``tests/test_docs.py`` checks that the checked-in page is what :func:`render` writes.
"""

from __future__ import annotations

import re
import sys
import types
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from iiwa_coop.config.schema import Scenario

PAGE = "docs/reference/scenario.md"  # from the repository's root
HEADER = """\
# Scenario keys

Every key a scenario file may hold, generated from the schema
(`iiwa_coop/config/schema.py`) by `python -m iiwa_coop.config.reference`; a test checks
that this page is current. A key not written takes its default; `required` keys have
none. The schema checks each key on its own (type, range, choices); what depends on
several keys (`control_dt` a whole multiple of `timestep`, `min < max` in the limits,
leaders and edges naming existing arms) is checked next, before anything runs. Either
way a bad value stops with one line naming the key, the value and what is valid (exit
code 2). `--set a.b=c` overrides any key; `[]` in a path stands for any entry of a list.
"""


@dataclass(frozen=True)
class Key:
    """One row of the reference."""

    path: str
    """The key's dotted path in a scenario file."""
    type: str
    """Its type, as YAML sees it."""
    default: str
    """Its default, or ``required``."""
    valid: str
    """The values the schema accepts beyond its type."""
    doc: str
    """Its attribute docstring, as Markdown on one line."""


@dataclass(frozen=True)
class Section:
    """One table: the keys of one model, under one path."""

    path: str
    """The section's path (``""`` for the top level)."""
    kind: str
    """The value of its ``type`` key, for a section chosen by type; else ``""``."""
    doc: str
    """The model's docstring, as Markdown."""
    keys: tuple[Key, ...]
    """Its keys, in the schema's order (``type`` first)."""


def _strip(annotation: Any) -> tuple[Any, list[Any]]:
    """The annotation without ``Annotated``, and the constraints it carried."""
    constraints: list[Any] = []
    while get_origin(annotation) is Annotated:
        annotation, *extra = get_args(annotation)
        for item in extra:
            constraints.extend(item.metadata if isinstance(item, FieldInfo) else [item])
    return annotation, constraints


def _members(annotation: Any) -> tuple[Any, ...]:
    """The members of a union (``X | Y`` or ``Union[X, Y]``), or the annotation alone."""
    if get_origin(annotation) in (Union, types.UnionType):
        return get_args(annotation)
    return (annotation,)


def _models(annotation: Any) -> list[type[BaseModel]]:
    """The section models an annotation holds, directly or as a list's items."""
    annotation, _ = _strip(annotation)
    if get_origin(annotation) is list:
        return _models(get_args(annotation)[0])
    found = []
    for member in _members(annotation):
        member, _ = _strip(member)
        if isinstance(member, type) and issubclass(member, BaseModel):
            found.append(member)
    return found


# pydantic's constraint objects (annotated_types' Gt, Ge, ...), by the attribute each holds
BOUNDS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def _constraints(constraints: list[Any]) -> list[str]:
    """Range, length, finiteness and pattern, as words."""
    names = (*BOUNDS, "min_length", "max_length", "allow_inf_nan", "pattern")
    given = {name: getattr(c, name) for c in constraints for name in names if hasattr(c, name)}
    words = [f"{sign} {given[name]:g}" for name, sign in BOUNDS.items() if name in given]
    low, high = given.get("min_length"), given.get("max_length")
    if low is not None and low == high:
        words.append(f"{low} items")
    elif low is not None:
        words.append("not empty" if low == 1 else f"at least {low} items")
    if high is not None and low != high:
        words.append(f"at most {high} items")
    if given.get("allow_inf_nan") is False:
        words.append("finite")
    if given.get("pattern"):
        words.append(f"matches `{given['pattern']}`")
    return words


def _describe(annotation: Any, constraints: list[Any]) -> tuple[str, list[str]]:
    """``(type, valid)`` of an annotation under the given constraints."""
    annotation, inner = _strip(annotation)
    constraints = constraints + inner
    if get_origin(annotation) in (Union, types.UnionType):
        if all(_models(m) for m in get_args(annotation)):
            return "section", []
        parts = [_describe(m, []) for m in get_args(annotation)]
        named = [t for t, _ in parts]
        return " or ".join(named), _constraints(constraints) + [v for _, vs in parts for v in vs]
    if annotation is type(None):
        return "null", []
    if get_origin(annotation) is Literal:
        values = [f"`{v}`" for v in get_args(annotation)]
        return "str", [values[0] if len(values) == 1 else "one of " + ", ".join(values)]
    if get_origin(annotation) is list:
        item, item_valid = _describe(get_args(annotation)[0], [])
        if item == "section" or all(v.startswith("each ") for v in item_valid):
            return f"list of {item}", _constraints(constraints) + item_valid
        return f"list of {item}", [*_constraints(constraints), "each " + ", ".join(item_valid)]
    if get_origin(annotation) is dict:
        return "mapping", _constraints(constraints)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "section", []
    name = getattr(annotation, "__name__", str(annotation))
    return {"str": "str", "int": "int", "float": "number", "bool": "bool"}.get(name, name), (
        _constraints(constraints)
    )


def markdown(text: str) -> str:
    """A docstring as Markdown on one line: Sphinx roles and literals to code spans,
    ``docs/x.md`` to a link from ``docs/reference/``, table pipes escaped."""
    text = " ".join(text.split())
    text = re.sub(r":\w+:`~([\w.]+)`", lambda m: f"`{m.group(1).rsplit('.', 1)[-1]}`", text)
    text = re.sub(r":\w+:`([\w.]+)`", r"`\1`", text)
    text = text.replace("``", "`")
    text = re.sub(r"\bdocs/(\w+)\.md\b", r"[\1.md](../\1.md)", text)
    return text.replace("|", "\\|")


def _default(field: FieldInfo) -> str:
    if field.is_required():
        return "required"
    value = field.default
    if isinstance(value, BaseModel):
        return ""
    if value is None:
        return "`null`"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, float):
        return f"`{value:g}`"
    if isinstance(value, list | dict) and not value:
        return f"`{value}`"
    if isinstance(value, list):
        return "`[" + ", ".join(f"{v:g}" for v in value) + "]`"
    return f"`{value}`"


def _key(path: str, field: FieldInfo) -> Key:
    type_name, valid = _describe(field.annotation, list(field.metadata))
    doc = markdown(field.description or "")
    return Key(path, type_name, _default(field), markdown("; ".join(valid)), doc)


def _kind(model: type[BaseModel]) -> str:
    """The value of a model's ``type`` key, if it has one."""
    field = model.model_fields.get("type")
    return "" if field is None else str(get_args(field.annotation)[0])


def sections(
    model: type[BaseModel] = Scenario, path: str = "", kind: str = ""
) -> Iterator[Section]:
    """The model's table, then those of its sections: the types of one key side by side,
    then what is below them."""
    head, below = _table(model, path, kind)
    yield head
    for group in below:
        tables = [_table(*sub) for sub in group]
        yield from (table for table, _ in tables)
        for _, deeper in tables:
            for deeper_group in deeper:
                for sub in deeper_group:
                    yield from sections(*sub)


def _table(
    model: type[BaseModel], path: str, kind: str
) -> tuple[Section, list[list[tuple[type[BaseModel], str, str]]]]:
    """The model's table, and its keys' sections as ``(model, path, kind)``, by key."""
    names = sorted(model.model_fields, key=lambda name: name != "type")
    keys, below = [], []
    for name in names:
        field = model.model_fields[name]
        full = f"{path}.{field.alias or name}" if path else field.alias or name
        key = _key(full, field)
        sub_path = f"{full}[]" if get_origin(_strip(field.annotation)[0]) is list else full
        subs = [(sub, sub_path, _kind(sub)) for sub in _models(field.annotation)]
        if subs and subs[0][2]:  # chosen by type: a link to each type's table
            links = [f"[`{k}`](#{_anchor(title(p, k))})" for _, p, k in subs]
            key = replace(key, valid="by `type`: " + ", ".join(links))
        elif subs:
            link = f"[section](#{_anchor(title(sub_path, ''))})"
            key = replace(key, type=key.type.replace("section", link))
        keys.append(key)
        if subs:
            below.append(subs)
    return Section(path, kind, markdown(model.__doc__ or ""), tuple(keys)), below


def title(path: str, kind: str) -> str:
    """The heading of a section's table."""
    text = f"`{path}`" if path else "Top level"
    return f"{text} with `type: {kind}`" if kind else text


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation but ``-`` and ``_`` dropped."""
    return re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")


def render() -> str:
    """The whole page."""
    lines = [HEADER]
    done: set[tuple[str, str]] = set()
    for section in sections():
        if (section.path, section.kind) in done:
            continue
        done.add((section.path, section.kind))
        lines += [f"## {title(section.path, section.kind)}", "", section.doc, ""]
        lines += ["| key | type | default | valid | meaning |", "| --- | --- | --- | --- | --- |"]
        for k in section.keys:
            lines.append(f"| `{k.path}` | {k.type} | {k.default} | {k.valid} | {k.doc} |")
        lines.append("")
    return "\n".join(lines)


def main(page: str = PAGE) -> None:
    """Write the page, by default to ``docs/reference/scenario.md`` under the current folder."""
    Path(page).write_text(render())


if __name__ == "__main__":
    main(*sys.argv[1:])
