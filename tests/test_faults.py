"""Faults: the schema, the mailboxes' exact semantics, and each fault's effect on circle10
(physics, 2 s) next to the fault-free run."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from iiwa_coop.comms.faults import FaultPlan, fault_windows
from iiwa_coop.comms.network import Network
from iiwa_coop.comms.topology import Schedule, Topology
from iiwa_coop.config import apply_override, parse_scenario, scenario_to_yaml
from iiwa_coop.config.schema import Delay, LeaderLoss, LinkDown, PacketLoss, SensorNoise
from iiwa_coop.results.metrics import stretch, summarize, tracking_error
from iiwa_coop.run.sim import simulate
from tests.conftest import load_raw

DT = 0.001

# ------------------------------------------------------------------------ schema and checks


def _parse(faults: list[dict], *overrides: str):
    raw = load_raw("circle10")
    for item in overrides:
        apply_override(raw, item)
    raw["faults"] = faults
    return parse_scenario(raw)


def test_every_fault_type_parses_and_round_trips():
    faults = [
        {"type": "link_down", "edge": [2, 7], "from": 1.0, "to": 2.5},
        {"type": "packet_loss", "probability": 0.2, "edges": [[1, 2]]},
        {"type": "delay", "steps": 5, "from": 3.0},
        {"type": "leader_loss", "arm": 5, "at": 4.0},
        {"type": "sensor_noise", "std": 1e-4, "to": 6.0},
        {"type": "actuator_fault", "arm": 4, "joint": 2, "from": 5.0, "to": 7.0},
    ]
    s, warnings = _parse(faults)
    assert warnings == []
    again, _ = parse_scenario(yaml.safe_load(scenario_to_yaml(s)))
    assert again == s.model_copy(update={"settle_time": s.settle_time_s})
    assert "from: 1.0" in scenario_to_yaml(s)
    windows = [(w.label, w.start_s, w.end_s) for w in fault_windows(s)]
    assert windows == [
        ("faults[0] link_down 2-7", 1.0, 2.5),
        ("faults[1] packet_loss p = 0.2", 0.0, 10.0),
        ("faults[2] delay 5 steps", 3.0, 10.0),
        ("faults[3] leader_loss arm 5", 4.0, 10.0),
        ("faults[4] sensor_noise std = 0.0001 m", 0.0, 6.0),
        ("faults[5] actuator_fault arm 4 joint 2", 5.0, 7.0),
    ]


def test_a_cut_that_strands_arms_warns_for_its_window_only():
    _, warnings = _parse(
        [{"type": "link_down", "edge": [2, 3], "from": 1.0, "to": 2.0}],
        "topology.edges=[[1, 2], [2, 3], [3, 4]]",
        "topology.leaders=[1]",
        "arms.count=4",
    )
    assert warnings == [
        "faults: for 1 s <= t < 2 s arms [3, 4] have no leader in their component "
        "(faults[0]): they cannot learn the command and will drift"
    ]


def test_a_leader_lost_with_another_in_its_component_does_not_warn():
    _, warnings = _parse([{"type": "leader_loss", "arm": 3, "at": 0.5}])
    assert warnings == []


# --------------------------------------------------------------------------- the mailboxes

# Three arms on a path 1 - 2 - 3 (0-based 0 - 1 - 2), arm 1 the leader. Directed pairs,
# sorted: (0, 1), (1, 0), (1, 2), (2, 1).
PATH = Topology(3, ((0, 1), (1, 2)), np.array([True, False, False]))
SCHEDULE = Schedule((0.0,), (PATH,))


def _model(cls, **fields):
    return cls.model_validate(fields)


def _network(*faults, seed: int = 0) -> Network:
    plan = FaultPlan(faults, 3, 1.0, DT, seed, SCHEDULE.message_pairs)
    return Network(SCHEDULE, faults=plan)


def _sent(step: int) -> tuple[np.ndarray, np.ndarray]:
    """What every arm sends at a step: (step, arm, 0) and (step, arm, 1), so a received
    value says exactly which step and which arm it came from."""
    arms = np.arange(3.0)
    vhat = np.column_stack([np.full(3, step), arms, np.zeros(3)])
    return vhat, vhat + np.array([0.0, 0.0, 1.0])


def _exchange(net: Network, step: int):
    return net.exchange(step * DT, *_sent(step))


def _heard(delivery) -> dict[tuple[int, int], int]:
    """(src, dst) -> the step the delivered value was sent at."""
    src = delivery.vhat[:, 1].astype(int)
    return {
        (int(a), int(b)): int(k)
        for a, b, k in zip(src, delivery.dst, delivery.vhat[:, 0], strict=True)
    }


def test_without_network_faults_the_mailboxes_match_the_plain_gather():
    plain = Network(SCHEDULE)
    faulty = _network(_model(LeaderLoss, type="leader_loss", arm=1, at=0.5))
    for step in range(5):
        a, b = _exchange(plain, step), _exchange(faulty, step)
        assert np.array_equal(a.dst, b.dst)
        assert np.array_equal(a.vhat, b.vhat) and np.array_equal(a.disp, b.disp)
        assert np.array_equal(a.leaders, b.leaders)
        assert not b.irregular.any()


def test_a_lost_message_leaves_the_last_value_received():
    net = _network(
        _model(PacketLoss, type="packet_loss", probability=1.0, edges=[[1, 2]], start=0.005)
    )
    for step in range(9):
        heard = _heard(_exchange(net, step))
        fresh = {(1, 2): step, (2, 1): step}
        held = step if step < 5 else 4
        assert heard == {(0, 1): held, (1, 0): held, **fresh}
    assert net.telemetry()["messages_lost"] == 2 and net.telemetry()["links_up"] == 4


def test_delayed_messages_carry_the_value_sent_that_many_periods_before():
    net = _network(_model(Delay, type="delay", steps=3))
    for step in range(8):
        delivery = _exchange(net, step)
        if step < 3:
            assert delivery.dst.size == 0  # nothing has arrived yet
        else:
            assert set(_heard(delivery).values()) == {step - 3}
            assert np.array_equal(delivery.disp[:, 2], np.ones(4))


def test_a_delay_window_starts_and_ends_cleanly():
    net = _network(_model(Delay, type="delay", steps=3, start=0.010, end=0.020))
    for step in range(25):
        delivery = _exchange(net, step)
        expected = step - 3 if 10 <= step < 20 else step
        assert set(_heard(delivery).values()) == {expected}
        assert delivery.irregular.all() == (step in (10, 20))


def test_a_link_down_delivers_nothing_and_forgets_what_it_held():
    net = _network(
        _model(LinkDown, type="link_down", edge=[2, 3], start=0.002, end=0.004),
        _model(PacketLoss, type="packet_loss", probability=1.0, edges=[[3, 2]], start=0.004),
    )
    for step in range(6):
        heard = _heard(_exchange(net, step))
        if step < 2:
            assert heard == {(0, 1): step, (1, 0): step, (1, 2): step, (2, 1): step}
        else:  # down at steps 2 and 3; from step 4 up again, but every message on it is lost
            assert heard == {(0, 1): step, (1, 0): step}
        assert net.telemetry()["links_up"] == (2 if step in (2, 3) else 4)


def test_a_lost_leader_stops_hearing_the_command():
    net = _network(_model(LeaderLoss, type="leader_loss", arm=1, at=0.003))
    leaders = [_exchange(net, step).leaders.tolist() for step in range(5)]
    assert leaders == [[True, False, False]] * 3 + [[False, False, False]] * 2


def test_packet_loss_drops_the_given_fraction_independently_and_repeatably():
    probability, steps = 0.2, 5000
    loss = _model(PacketLoss, type="packet_loss", probability=probability)

    def lost_counts(seed: int) -> np.ndarray:
        plan = FaultPlan([loss], 3, 10.0, DT, seed, SCHEDULE.message_pairs)
        return np.array([plan.lost(step) for step in range(steps)])

    lost = lost_counts(7)
    n = lost.size
    assert abs(lost.mean() - probability) < 4 * np.sqrt(probability * (1 - probability) / n)
    # the two directions of one edge are independent: P(both) = p^2
    both = (lost[:, 0] & lost[:, 1]).mean()
    assert abs(both - probability**2) < 4 * np.sqrt(probability**2 / steps)
    assert np.array_equal(lost, lost_counts(7))
    assert not np.array_equal(lost, lost_counts(8))


def test_fault_windows_resolve_to_control_steps():
    noise = _model(SensorNoise, type="sensor_noise", std=1e-4, start=0.0015, end=0.003)
    plan = FaultPlan([noise], 3, 1.0, DT, 0, SCHEDULE.message_pairs)
    assert [plan.sensor_noise(step) is not None for step in range(5)] == [
        False,
        False,
        True,
        False,
        False,
    ]


def test_sensor_noise_has_the_given_std():
    noise = _model(SensorNoise, type="sensor_noise", std=1e-4)
    plan = FaultPlan([noise], 3, 10.0, DT, 0, SCHEDULE.message_pairs)
    draws = np.array([plan.sensor_noise(step) for step in range(4000)])
    assert abs(draws.std() / 1e-4 - 1) < 0.02  # 36000 draws: 1 sigma is 0.4 %
    assert abs(draws.mean()) < 4 * 1e-4 / np.sqrt(draws.size)


# ------------------------------------------------------------------- the faults in a run

RUN_S = 2.0


def _run(faults: list[dict], *overrides: str):
    s, warnings = _parse(
        faults, f"duration={RUN_S}", "output.video=false", "output.plots=false", *overrides
    )
    rollout = simulate(s)
    assert rollout.status == "completed", rollout.message
    return rollout, summarize(rollout), warnings


@pytest.fixture(scope="module")
def fault_free():
    return _run([])


def _window(series, start_s: float, end_s: float = np.inf) -> np.ndarray:
    return (series["t"] >= start_s - 1e-12) & (series["t"] < end_s)


def test_packet_loss_of_20_percent_keeps_tracking_and_stretch(fault_free):
    rollout, m, _ = _run([{"type": "packet_loss", "probability": 0.2}])
    series = rollout.series
    lost_fraction = series["messages_lost"].sum() / series["links_up"].sum()
    assert abs(lost_fraction - 0.2) < 0.01  # 48000 messages
    assert m["observer_error_max"] > 2 * fault_free[1]["observer_error_max"]  # the effect
    assert m["tracking_error_max_m"] < 1e-3  # measured 2.2e-4 (fault-free 1.3e-4)
    assert m["stretch_max_m"] < 2e-3  # measured 4.6e-6


def test_a_link_down_that_keeps_the_graph_connected_converges_as_before(fault_free):
    rollout, m, warnings = _run([{"type": "link_down", "edge": [1, 2], "from": 0.0, "to": RUN_S}])
    assert warnings == []
    assert (rollout.series["links_up"] == 22).all()  # 12 edges, both ways, less one edge
    assert m["tracking_error_max_m"] < 1.2 * fault_free[1]["tracking_error_max_m"]
    assert m["formation_error_max_m"] < 1.2 * fault_free[1]["formation_error_max_m"]


def test_a_leader_lost_with_another_leader_left_converges_as_before(fault_free):
    rollout, m, warnings = _run([{"type": "leader_loss", "arm": 3, "at": 0.5}])
    assert warnings == []
    leaders = rollout.series["leaders"]
    after = _window(rollout.series, 0.5)
    assert leaders[~after, 2].all() and not leaders[after, 2].any()
    assert leaders[:, [4, 7, 9]].all()
    assert m["tracking_error_max_m"] < 2 * fault_free[1]["tracking_error_max_m"]  # 1.7e-4


def test_losing_the_only_leader_warns_and_drifts(fault_free):
    rollout, _, warnings = _run(
        [{"type": "leader_loss", "arm": 3, "at": 0.5}], "topology.leaders=[3]"
    )
    assert len(warnings) == 1 and "have no leader" in warnings[0]
    err = tracking_error(rollout.series).max(axis=1)
    before = err[_window(rollout.series, 0.4, 0.5)].max()
    # With one leader the error of the observer's reaching phase decays slowly: measured
    # 3.3e-3 m over 0.4 to 0.5 s (shared-rate and zero-order holds; 5.7e-4 with the
    # first-order hold, whose overshoot happened to offset it).
    kept, _, _ = _run([], "topology.leaders=[3]")
    kept_err = tracking_error(kept.series).max(axis=1)
    kept_end = kept_err[-1]
    # until the loss the run is the one that keeps its leader, to the bit
    upto = _window(rollout.series, 0.0, 0.5)
    np.testing.assert_array_equal(err[upto], kept_err[upto])
    assert before < 5e-3
    # measured at 2 s: 1.2e-2 m (the arms go on with the last command rate they shared;
    # 0.11 m with the first-order hold), against 1.25e-3 m keeping the leader
    assert err[-1] > 1e-2 and err[-1] > 3 * before
    assert err[-1] > 5 * kept_end
    assert not rollout.series["leaders"][_window(rollout.series, 0.5)].any()


def test_a_five_step_delay_keeps_the_error_bounded(fault_free):
    _, m, _ = _run([{"type": "delay", "steps": 5}])
    assert m["tracking_error_max_m"] > 3 * fault_free[1]["tracking_error_max_m"]  # the effect
    assert m["tracking_error_max_m"] < 5e-3  # measured 2.5e-3
    assert m["observer_error_max"] < 5e-2  # measured 1.4e-2 m/s: the sign term chatters
    assert m["stretch_max_m"] < 2e-3


def test_sensor_noise_of_0_1_mm_keeps_the_error_bounded(fault_free):
    rollout, m, _ = _run([{"type": "sensor_noise", "std": 1e-4}])
    series = rollout.series
    noise = series["ee_pos_measured"] - series["ee_pos"]
    assert abs(noise.std() / 1e-4 - 1) < 0.02  # recorded ee_pos is the true one
    assert m["formation_error_max_m"] > 2 * fault_free[1]["formation_error_max_m"]
    assert m["tracking_error_max_m"] < 1e-3  # measured 1.4e-4


def test_a_stuck_joint_completes_and_the_welds_show_the_conflict(fault_free):
    fault = {"type": "actuator_fault", "arm": 4, "joint": 1, "from": 0.5, "to": RUN_S}
    rollout, m, _ = _run([fault])
    series, base = rollout.series, fault_free[0].series
    on = _window(series, 0.5)
    assert np.all(series["joint_vel_target"][on, 3, 0] == 0.0)
    others = np.ones((10, 7), bool)
    others[3, 0] = False
    assert np.array_equal(series["joint_vel_target"][:, others], series["joint_vel_cmd"][:, others])
    assert np.abs(series["joint_vel_cmd"][on, 3, 0]).max() > 0.1  # the controller asks for it
    assert stretch(series)[on].max() > 2 * stretch(base)[on].max()  # 5.0e-6 vs 1.3e-6 m
    assert series["weld_force"][on].max() > 5 * base["weld_force"][on].max()  # 40 vs 2.6 N
    assert m["tracking_error_max_m"] > 3 * fault_free[1]["tracking_error_max_m"]
