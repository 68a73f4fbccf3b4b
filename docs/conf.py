"""Sphinx: the API reference, built from the docstrings (``sphinx-build -W docs <out>``).

The pages under ``docs/`` are Markdown for GitHub; Sphinx reads only ``docs/api/*.rst``,
which document each subpackage with autodoc. References to the project's own objects
must resolve (``nitpicky``); those to other libraries' types are plain text, as the build
runs offline (no intersphinx).
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "disable")  # autodoc imports the modules; no GL needed

project = "iiwa-coop"
author = "the iiwa-coop authors"
copyright = "the iiwa-coop authors, Apache-2.0"
extensions = ["sphinx.ext.autodoc"]
root_doc = "api/index"
source_suffix = {".rst": "restructuredtext"}
exclude_patterns = ["_build", "reference"]
html_theme = "alabaster"
html_static_path: list[str] = []

autodoc_default_options = {
    "members": True,
    "undoc-members": True,
    "private-members": True,
    "show-inheritance": True,
}
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_class_signature = "separated"
autodoc_inherit_docstrings = False  # gymnasium.Env's docstrings are not this project's
nitpicky = True  # every reference to a name of the project must resolve
# Sphinx marks every annotation's reference "refspecific" (searched fuzzily), so the builtin
# ``type`` in an annotation matches every field named ``type``: that ambiguity is not ours.
suppress_warnings = ["ref.python"]
nitpick_ignore_regex = [
    # other libraries' names: not linked, as the build is offline (no intersphinx)
    (
        r"py:.*",
        r"(np|numpy|mujoco|pathlib|os|types|collections|xml|yaml|matplotlib|pydantic"
        r"|pydantic_core|networkx|gymnasium|pettingzoo|argparse|PIL|rerun|rr|numba)\..*",
    ),
    # names that signatures show as written in annotations: type aliases, the schema's
    # annotated types and their arguments, names imported from other libraries
    (
        r"py:class",
        r"Positive|NonNegative|Finite|Interval|Edge|Vector3|Plane|GraphName|Fault"
        r"|AnyFault|TrajectorySpec|OrientationPart|Overrides|Status|StopSignal|MAX_ARMS"
        r"|NAME_PATTERN|MIN_PAYLOAD_MASS_KG|_as_rows|_as_parts|Field|BeforeValidator"
        r"|ErrorDetails|Path",
    ),
]


def _public_path(app, env, node, contnode):  # type: ignore[no-untyped-def]
    """A reference to a re-exported name, as users import it (``iiwa_coop.config.Scenario``,
    or ``CoopTransportEnv`` in :mod:`iiwa_coop.envs`), resolves to the object where it is
    defined and documented."""
    target = str(node.get("reftarget", ""))
    if node.get("refdomain") != "py":
        return None
    if not target.startswith("iiwa_coop.") and node.get("py:module"):
        target = f"{node['py:module']}.{target}"
    obj = _find(target)
    if obj is None:
        return None
    canonical = f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}"
    if canonical in (target, "."):
        return None
    return env.get_domain("py").resolve_xref(
        env, node["refdoc"], app.builder, node["reftype"], canonical, node, contnode
    )


def _find(dotted: str) -> object | None:
    """The object a dotted path names: a module, then attributes (a class, its method)."""
    parts = dotted.split(".")
    for split in range(len(parts) - 1, 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for name in parts[split:]:
            obj = getattr(obj, name, None)
        return obj
    return None


def setup(app):  # type: ignore[no-untyped-def]
    app.connect("missing-reference", _public_path)
