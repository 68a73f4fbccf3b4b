"""The per-arm interface: the paper's scheme written per arm through it reproduces the
compiled reference's run to the bit, and what an arm is handed is its own (a non-neighbour's
state cannot reach it; a neighbour's message does)."""

from __future__ import annotations

import numpy as np
import pytest

from iiwa_coop.arms.interface import ArmView, Inbox
from iiwa_coop.arms.team import ArmTeam
from iiwa_coop.comms.faults import FaultPlan
from iiwa_coop.config import load_scenario
from iiwa_coop.control.controller import Sensing
from iiwa_coop.results.metrics import summarize
from iiwa_coop.run.assemble import build_schedule, build_team, build_trajectory
from iiwa_coop.run.sim import simulate
from tests.conftest import SCENARIOS

PAPER_ARM = "controller.method=iiwa_coop.arms.paper_arm:PaperArmController"
# circle10's graph (scenarios/circle10.yaml), 0-based: arm 0's neighbours are 1 and 9
ARM, NEIGHBOUR, NON_NEIGHBOUR = 0, 1, 4
FAULTS = (
    "faults=[{type: packet_loss, probability: 0.3}, {type: link_down, edge: [1, 2], "
    "from: 0.05, to: 0.15}, {type: delay, steps: 3, from: 0.1, to: 0.2}, "
    "{type: leader_loss, arm: 3, at: 0.2}, {type: sensor_noise, std: 1.0e-5, from: 0.2}]"
)

NOISE_FROM_THE_START = "faults=[{type: sensor_noise, std: 1.0e-5, from: 0.0}]"


def _pair(name: str, *overrides: str, params: tuple[str, ...] = ()):
    ref = load_scenario(SCENARIOS / name, list(overrides))[0]
    per_arm = load_scenario(SCENARIOS / name, [*overrides, PAPER_ARM, *params])[0]
    return simulate(ref), simulate(per_arm)


@pytest.mark.parametrize(
    ("mode", "extra", "params"),
    [
        ("kinematic", (), ()),
        ("physics", (), ()),
        (
            "kinematic",
            (FAULTS, "observer.hold=first_order"),
            ("controller.params.hold=first_order",),
        ),
        ("physics", (NOISE_FROM_THE_START,), ()),
    ],
    ids=["kinematic", "physics", "faults-first-order", "sensor-noise-from-the-start"],
)
def test_the_paper_per_arm_is_the_compiled_run_to_the_bit(mode, extra, params):
    """circle10 for 0.3 s: every recorded series, so tracking_error_max_m and stretch_max_m,
    equal (a gap of 0.0, not merely < 1e-12), faults, switches of leaders and delays too."""
    ref, per_arm = _pair("circle10.yaml", f"mode={mode}", "duration=0.3", *extra, params=params)
    assert ref.status == per_arm.status == "completed"
    assert list(ref.series) == list(per_arm.series)
    for name, values in ref.series.items():
        np.testing.assert_array_equal(per_arm.series[name], values, err_msg=name)
    a, b = summarize(ref), summarize(per_arm)
    for key in ("tracking_error_max_m", "stretch_max_m", "observer_error_max"):
        if key in a:
            assert b[key] == a[key], key
    assert a["tracking_error_max_m"] > 1e-4  # it did track (not a run that stood still)
    if extra == (NOISE_FROM_THE_START,):  # noisy from the very first period, for both
        assert (ref.series["ee_pos_measured"][0] != ref.series["ee_pos"][0]).all()
    if extra and "messages_lost" in ref.series:
        assert per_arm.series["messages_lost"].sum() > 0
        assert not per_arm.series["leaders"][-1, 2]  # arm 3 lost the command


def test_the_paper_per_arm_counts_the_step_cap_as_the_compiled_run():
    """``rnn_step`` of a period / 25 000 takes each arm's network past its cap of 20 000
    steps in every one of the 6 periods: the per-arm team counts them as the compiled run
    does, and warns."""
    step = "controller.rnn_step=4e-08"
    ref, per_arm = _pair(
        "circle10.yaml", "mode=kinematic", "duration=0.006", step,
        params=("controller.params.rnn_step=4e-08",),
    )  # fmt: skip
    assert summarize(ref)["rnn_step_cap_periods"] == 6
    assert summarize(per_arm)["rnn_step_cap_periods"] == 6
    assert any("exact steps per arm" in w for w in per_arm.warnings)


class Probe:
    """Sends its own flange position and joint angles; keeps what it was handed."""

    message_size = 10

    def __init__(self) -> None:
        self.handed: list[tuple[ArmView, Inbox | None]] = []

    def reset(self, view: ArmView) -> None:
        self.handed = [(view, None)]

    def send(self, view: ArmView) -> np.ndarray:
        return np.concatenate([view.flange_pos_m, view.q_rad])

    def act(self, view: ArmView, inbox: Inbox) -> np.ndarray:
        self.handed.append((view, inbox))
        return np.zeros(7)


@pytest.fixture(scope="module")
def probed():
    s = load_scenario(SCENARIOS / "circle10.yaml", ["mode=kinematic", FAULTS])[0]
    schedule = build_schedule(s)
    arms = [Probe() for _ in range(s.arms.count)]
    team = build_team(s, schedule, build_trajectory(s), FaultPlan.from_scenario(s, schedule), arms)
    rng = np.random.default_rng(0)
    sensing = Sensing(
        rng.uniform(-1, 1, (10, 7)), rng.uniform(-1, 1, (10, 3)), rng.uniform(-1, 1, (10, 3, 7))
    )
    team.reset(sensing)
    return team, arms, sensing


def _handed(team: ArmTeam, arms: list[Probe], sensing: Sensing, t_s: float) -> tuple:
    """Arm 0's view and inbox at ``t_s`` from ``sensing`` (a fault-free network is stateless
    between calls; with faults the state is the same before each of the calls compared)."""
    team.command(t_s, sensing, 1e-3)
    return arms[ARM].handed[-1]


def _fields(view: ArmView, inbox: Inbox) -> list:
    cmd = view.command
    command = [] if cmd is None else [cmd.displacement_m, cmd.velocity_m_s, cmd.rate_m_s2]
    scalars = [view.arm, view.t_s, view.dt_s, view.limits, view.topology_index]
    arrays = [view.q_rad, view.flange_pos_m, view.jacobian, *command]
    arrays += [inbox.senders, inbox.messages, inbox.delivered, inbox.age_steps]
    return scalars + [a.tobytes() for a in arrays]


def _changed(sensing: Sensing, arm: int, scale: float) -> Sensing:
    q, ee, jac = sensing.q.copy(), sensing.ee_pos.copy(), sensing.jac.copy()
    q[arm] *= scale
    ee[arm] *= scale
    jac[arm] *= scale
    return Sensing(q, ee, jac)


def test_a_non_neighbour_cannot_reach_an_arm(probed):
    team, arms, sensing = probed
    s = load_scenario(SCENARIOS / "circle10.yaml", ["mode=kinematic"])[0]
    team = build_team(s, build_schedule(s), build_trajectory(s), None, arms)  # no faults
    team.reset(sensing)
    before = _fields(*_handed(team, arms, sensing, 0.01))
    after = _fields(*_handed(team, arms, _changed(sensing, NON_NEIGHBOUR, 1.7), 0.01))
    assert after == before  # to the bit
    moved = _fields(*_handed(team, arms, _changed(sensing, NEIGHBOUR, 1.7), 0.01))
    assert moved[:9] + moved[10:] == before[:9] + before[10:]  # all but the inbox's messages
    assert moved[9] != before[9]
    inbox = arms[ARM].handed[-1][1]
    assert inbox.senders.tolist() == [1, 9, -1]  # padded to arm 2's three neighbours
    slot = inbox.senders.tolist().index(NEIGHBOUR)
    np.testing.assert_array_equal(inbox.messages[slot, :3], 1.7 * sensing.ee_pos[NEIGHBOUR])


def test_what_an_arm_is_handed_holds_only_its_own_data(probed):
    """No array it is handed shares memory with the team's sensing, the memory behind each
    holds no more than this arm's own values (31 for its joints, flange and Jacobian; its
    inbox's own), and none can be written (it cannot change what the others see)."""
    team, arms, sensing = probed
    team.reset(sensing)
    view, inbox = _handed(team, arms, sensing, 0.0)
    own = (view.q_rad, view.flange_pos_m, view.jacobian)
    mail = (inbox.messages, inbox.delivered, inbox.age_steps)
    for a, size in [*((a, 7 + 3 + 21) for a in own), *((a, a.size) for a in mail)]:
        assert not np.shares_memory(a, sensing.q) and not np.shares_memory(a, sensing.jac)
        assert not np.shares_memory(a, sensing.ee_pos)
        root = a
        while root.base is not None:
            root = root.base
        assert root.size <= size
        with pytest.raises(ValueError, match="read-only"):
            a.flat[0] = 0
    np.testing.assert_array_equal(view.q_rad, sensing.q[ARM])
    assert view.command is None  # arm 1 is not a leader in circle10 (3, 5, 8, 10 are)
    assert arms[2].handed[-1][0].command is not None


def test_faults_reach_the_inbox(probed):
    """Under the delay window messages arrive 3 periods old; a cut link's slot is empty."""
    team, arms, sensing = probed
    team.reset(sensing)
    youngest, cut = [], []
    for step in range(250):
        inbox = _handed(team, arms, sensing, step * 1e-3)[1]
        youngest.append(inbox.age_steps[inbox.delivered].min(initial=99))
        cut.append(bool(inbox.delivered[inbox.senders.tolist().index(NEIGHBOUR)]))
    assert min(youngest[100:200]) == 3 and min(youngest[:100]) == 0  # delay in [0.1, 0.2) s
    assert not any(cut[50:150]) and any(cut[:50]) and any(cut[150:])  # link 1-2 cut
