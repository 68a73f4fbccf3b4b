"""The assembly step: a run is made once (scene, controller), the loop builds nothing, and a
stop while a run is assembled leaves no run folder."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from iiwa_coop.config import load_scenario
from iiwa_coop.control.avoidance import Avoidance
from iiwa_coop.control.controller import CooperativeController
from iiwa_coop.errors import UsageError
from iiwa_coop.run import assemble as assembly
from iiwa_coop.run.runner import run_scenario
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import Scene
from tests.conftest import SCENARIOS

SIM = Path(assembly.__file__).with_name("sim.py")
QUICK = ["mode=kinematic", "duration=0.02", "output.video=false", "output.plots=false"]
FAULTS = SCENARIOS / "circle10_faults.yaml"  # its faults need its whole duration: assembled only


def _counted(monkeypatch, cls: type) -> list[object]:
    """The instances of ``cls`` made from now on (its real ``__init__`` runs)."""
    made: list[object] = []
    real = cls.__init__

    def counting(self, *args, **kwargs):
        made.append(self)
        real(self, *args, **kwargs)

    monkeypatch.setattr(cls, "__init__", counting)
    return made


@pytest.mark.slow  # a whole run_scenario with the rows compiled: 41 s of the quick tier cold
def test_a_run_builds_its_scene_and_controller_once(monkeypatch):
    """crowded8 with controller.avoidance, whose damper rows sense the scene: through
    run_scenario, one Scene, one controller, one Avoidance, and all on that one scene."""
    s, _ = load_scenario(SCENARIOS / "crowded8.yaml", QUICK)
    assert s.controller.avoidance is not None
    scenes = _counted(monkeypatch, Scene)
    controllers = _counted(monkeypatch, CooperativeController)
    avoidances = _counted(monkeypatch, Avoidance)
    result = run_scenario(s, write=False)
    assert result.rollout.status == "completed"
    assert (len(scenes), len(controllers), len(avoidances)) == (1, 1, 1)
    assert result.rollout.scene is scenes[0]
    assert avoidances[0].scene is scenes[0]


def test_the_plan_s_parts_are_the_ones_its_controller_uses():
    s, _ = load_scenario(FAULTS, ["mode=kinematic"])
    plan = assembly.assemble(s)
    controller = plan.controller
    assert isinstance(controller, CooperativeController)
    assert controller.network is plan.network and plan.network is not None
    assert controller.trajectory is plan.trajectory
    assert plan.network.schedule is plan.schedule and plan.faults is not None
    assert (plan.start_joints_rad == plan.scene.config.initial_joints_rad).all()


@pytest.mark.parametrize(
    ("commanded_by", "has_network"), [("one_agent", False), ("agent_per_arm", True)]
)
def test_agents_plans_carry_the_network_their_messages_need(commanded_by, has_network):
    s, _ = load_scenario(FAULTS, ["mode=kinematic"])
    plan = assembly.assemble(s, commanded_by=commanded_by)
    assert isinstance(plan.controller, assembly.AgentsCommand)
    assert (plan.network is not None) == has_network
    assert plan.controller.network is plan.network


def test_the_loop_imports_no_builder():
    """sim.py runs a plan: from the assembly it takes the plan and ``assemble`` only, and
    it imports nothing that builds a scene."""
    tree = ast.parse(SIM.read_text())
    imported = {
        (node.module, alias.name)
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    from_assembly = {name for module, name in imported if module == "iiwa_coop.run.assemble"}
    assert from_assembly == {"RunPlan", "assemble"}
    assert not [name for _, name in imported if name.startswith("build_")]


def test_a_stop_while_a_run_is_assembled_leaves_no_folder(monkeypatch, tmp_path):
    """A SIGINT (KeyboardInterrupt) while the controller is made, after the scene: it ends
    run_scenario before the run folder exists, as one while the scene is built does."""

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(assembly, "build_controller", interrupted)
    s, _ = load_scenario(SCENARIOS / "circle10.yaml", [*QUICK, f"output.dir={tmp_path}"])
    with pytest.raises(KeyboardInterrupt):
        run_scenario(s)
    assert list(tmp_path.iterdir()) == []


def test_a_stop_as_the_run_begins_is_the_folders_status(tmp_path):
    """A SIGINT (KeyboardInterrupt) at the progress line of t = 0, when the folder exists and
    the loop does not yet hold the signals: run_scenario re-raises it, and summary.json says
    interrupted, never running."""

    def progress(t_s: float, wall_s: float) -> None:
        raise KeyboardInterrupt

    s, _ = load_scenario(SCENARIOS / "circle10.yaml", [*QUICK, f"output.dir={tmp_path}"])
    with pytest.raises(KeyboardInterrupt):
        run_scenario(s, progress=progress)
    (summary,) = tmp_path.glob("circle10-*/summary.json")
    assert json.loads(summary.read_text())["status"] == "interrupted"


def test_a_plan_holds_its_own_scene():
    s, _ = load_scenario(SCENARIOS / "circle10.yaml", QUICK)
    plan = assembly.assemble(s)
    with pytest.raises(UsageError, match="a plan holds its own"):
        simulate(plan, scene=plan.scene)
