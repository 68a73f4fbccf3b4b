"""Scenario files as data: the schema (:mod:`~iiwa_coop.config.schema`), loading with
``--set`` overrides and one clear error per bad key (:mod:`~iiwa_coop.config.load`), and
the checks across keys (:mod:`~iiwa_coop.config.checks`).

Importing this package loads neither MuJoCo nor numba; turning a Scenario into a scene, a
controller and the rest is :mod:`iiwa_coop.run.assemble`.
"""

from __future__ import annotations

from iiwa_coop.config.checks import check_scenario, initial_joints_rad, worst_direction_speed_m_s
from iiwa_coop.config.load import (
    apply_override,
    load_scenario,
    parse_scenario,
    read_yaml,
    scenario_to_yaml,
)
from iiwa_coop.config.schema import Method, Scenario

__all__ = [
    "Method",
    "Scenario",
    "apply_override",
    "check_scenario",
    "initial_joints_rad",
    "load_scenario",
    "parse_scenario",
    "read_yaml",
    "scenario_to_yaml",
    "worst_direction_speed_m_s",
]
