"""Bad input through the command line: exit code 2, one line naming the key, the value and
what is valid, no traceback, nothing run. Unusual but legal choices: a warning, printed once."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.optimize import linprog

from iiwa_coop.cli import main
from iiwa_coop.config import initial_joints_rad, parse_scenario, worst_direction_speed_m_s
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.world.arm import flange_jacobians
from iiwa_coop.world.scene import build_scene
from tests.conftest import load_raw


@pytest.fixture(autouse=True)
def _keep_sigterm_handler():
    """main() installs its SIGTERM handler; give pytest its own back afterwards."""
    previous = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, previous)


@pytest.fixture
def circle10_file(tmp_path) -> Path:
    raw = load_raw("circle10")
    raw["output"] = {"dir": str(tmp_path / "runs"), "video": False, "plots": False}
    path = tmp_path / "circle10.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def _cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def _assert_one_error_line(err: str, *fragments: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


POSITIVE_KEYS = [
    "duration",
    "timestep",
    "control_dt",
    "controller.eps",
    "observer.k1",
    "observer.k2",
    "observer.k3",
]


@pytest.mark.parametrize("key", POSITIVE_KEYS)
@pytest.mark.parametrize(
    ("text", "shown", "valid"),
    [("0", "0", "> 0"), ("-1", "-1", "> 0"), (".nan", "nan", "finite"), (".inf", "inf", "finite")],
)
def test_positive_keys_reject_zero_negative_nan_inf(capsys, circle10_file, key, text, shown, valid):
    code, _, err = _cli(capsys, "validate", str(circle10_file), "--set", f"{key}={text}")
    assert code == 2
    _assert_one_error_line(err, f"error: {key}: got {shown}", valid)


CASES = [
    # (override, key, value as printed, what is valid)
    ("controller.kk=3", "controller.kk", "3", "did you mean 'k'?"),
    ("observer.k4=3", "observer.k4", "3", "valid keys: k1, k2, k3"),
    ("duration=ten", "duration", "'ten'", "number"),
    ("arms.count='3'", "arms.count", "'3'", "integer"),
    ("arms.count=2.5", "arms.count", "2.5", "integer"),
    ("arms=5", "arms", "5", "a section"),
    ("mode=fly", "mode", "'fly'", "'physics'"),
    ("control_dt=0.0015", "control_dt", "0.0015", "whole multiple of timestep (0.001)"),
    ("arms.count=1", "arms.count", "1", ">= 2"),
    ("arms.count=201", "arms.count", "201", "<= 200"),
    ("topology.leaders=[3, 5, 11]", "topology.leaders[2]", "11", "1..10"),
    ("topology.edges=[[1, 2], [2, 11]]", "topology.edges[1]", "[2, 11]", "1..10"),
    ("topology.edges=[[1, 1], [1, 2]]", "topology.edges[0]", "[1, 1]", "no self-loops"),
    (
        "topology.switches=[{at: 20.0, graph: ring, leaders: [1]}]",
        "topology.switches[0].at",
        "20.0",
        "inside the run",
    ),
    (
        "topology.switches=[{at: 5.0, graph: ring, leaders: [1]}, "
        "{at: 3.0, graph: star, leaders: [1]}]",
        "topology.switches[1].at",
        "3.0",
        "increasing switch times",
    ),
    ("trajectory.type=spiral", "trajectory.type", "'spiral'", "circle, rhodonea, line"),
    ("controller.method=magic", "controller.method", "'magic'", "'rnn'"),
    ("arms.joint_limits=[1, -1]", "arms.joint_limits", "[1.0, -1.0]", "min < max"),
    ("arms.velocity_limits=[0.7, 0.7]", "arms.velocity_limits", "[0.7, 0.7]", "min < max"),
    ("arms.joint_limits=[-0.5, 0.5]", "arms.initial_joints (arm", "", "inside arms.joint_limits"),
    ("payload.mass=1e-30", "payload.mass", "1e-30", ">= 1e-06"),
    ("trajectory.period=0.5", "trajectory (peak speed, m/s)", "1.256637", "worst direction"),
    ("faults=[{type: leader_loss, arm: 12, at: 1.0}]", "faults[0].arm", "12", "1..10"),
    (
        "faults=[{type: link_down, edge: [1, 12], from: 0.0, to: 1.0}]",
        "faults[0].edge",
        "[1, 12]",
        "1..10",
    ),
    (
        "faults=[{type: actuator_fault, arm: 1, joint: 8, from: 0.0, to: 1.0}]",
        "faults[0].joint",
        "8",
        "1..7",
    ),
    ("faults=[{type: meteor}]", "faults[0].type", "'meteor'", "link_down, packet_loss, delay"),
    (
        "faults=[{type: link_down, edge: [1, 2], form: 0.0, to: 1.0}]",
        "faults[0].form",
        "0.0",
        "did you mean 'from'?",
    ),
    ("faults=[{type: delay, steps: 2, from: 2.0, to: 1.0}]", "faults[0].to", "1.0", "from (2)"),
    ("faults=[{type: sensor_noise, std: 1e-4, from: 20.0}]", "faults[0].from", "20.0", "[0, 10"),
    ("faults=[{type: packet_loss, probability: 1.5}]", "faults[0].probability", "1.5", "<= 1"),
    ("faults=[{type: delay}]", "faults[0].steps", "nothing", "required"),
    (
        "arms.count=12",
        "topology.edges",
        "'edges over arms 1 to 10'",
        "arms [11, 12] are in no edge and no leader",
    ),
    ("name=my run", "name", "'my run'", "letters, digits, '_', '.' and '-' only (no spaces)"),
    (
        "trajectory={type: rhodonea, petals: 2}",
        "trajectory.petals",
        "2",
        "renamed: write trajectory.k (the k of r = A cos(k phi)",
    ),
]


@pytest.mark.parametrize(("override", "key", "value", "valid"), CASES)
def test_bad_value_names_key_value_and_valid(capsys, circle10_file, override, key, value, valid):
    code, _, err = _cli(capsys, "validate", str(circle10_file), "--set", override)
    assert code == 2
    _assert_one_error_line(err, f"error: {key}", f"got {value}", valid)


def test_initial_joints_beyond_the_hardware_range(capsys, circle10_file):
    code, _, err = _cli(
        capsys,
        *("validate", str(circle10_file), "--set", "arms.joint_limits=[-3, 3]"),
        *("--set", "arms.initial_joints.values=[[0, 2.5, 0, 0, 0, 0, 0]]"),
    )
    assert code == 2
    _assert_one_error_line(err, "arms.initial_joints (arm 1, joint 2)", "2.5", "hardware range")


def test_exponents_without_a_dot_are_numbers_in_files_too(capsys, tmp_path):
    """YAML 1.1 reads 5e-5 as text; the scenario reader takes it as YAML 1.2 does."""
    text = (Path(__file__).parents[1] / "scenarios" / "circle10.yaml").read_text()
    path = tmp_path / "exponent.yaml"
    path.write_text(text.replace("eps: 5.0e-5", "eps: 5e-5"))
    assert "eps: 5e-5" in path.read_text()
    code, _, err = _cli(capsys, "validate", str(path))
    assert code == 0, err


def test_missing_required_key(capsys, tmp_path):
    raw = load_raw("circle10")
    del raw["arms"]["count"]
    path = tmp_path / "no_count.yaml"
    path.write_text(yaml.safe_dump(raw))
    code, _, err = _cli(capsys, "validate", str(path))
    assert code == 2
    _assert_one_error_line(err, "error: arms.count: got nothing; this key is required")


def test_yaml_syntax_error_gives_its_line(capsys, tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: x\narms: {count: 3\n")
    code, _, err = _cli(capsys, "validate", str(path))
    assert code == 2
    _assert_one_error_line(err, "broken.yaml line 3, column 1", "starts at line 2")


def test_missing_file(capsys, tmp_path):
    code, _, err = _cli(capsys, "run", str(tmp_path / "nope.yaml"))
    assert code == 2
    _assert_one_error_line(err, "nope.yaml", "expected an existing YAML file")


def test_malformed_override(capsys, circle10_file):
    code, _, err = _cli(capsys, "validate", str(circle10_file), "--set", "duration")
    assert code == 2
    _assert_one_error_line(err, "error: --set: got 'duration'", "KEY=VALUE")


def test_bad_input_runs_nothing(capsys, circle10_file, tmp_path):
    code, _, err = _cli(capsys, "run", str(circle10_file), "--set", "duration=0")
    assert code == 2
    _assert_one_error_line(err, "error: duration: got 0")
    assert not (tmp_path / "runs").exists()


def test_output_folder_under_a_file(capsys, circle10_file, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    code, _, err = _cli(
        capsys, "run", str(circle10_file), "--set", f"output.dir={blocker / 'runs'}"
    )
    assert code == 2
    _assert_one_error_line(err, "error: output.dir", "a_file", "expected a folder")


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_output_folder_that_cannot_be_created(capsys, circle10_file):
    """/proc refuses new folders even to root: the run fails before it starts."""
    code, _, err = _cli(
        capsys, "run", str(circle10_file), "--set", "output.dir=/proc/iiwa-coop-runs"
    )
    assert code == 2
    _assert_one_error_line(err, "error: output.dir: got '/proc/iiwa-coop-runs'")


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("warning: ")]


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        (
            [
                "topology.edges=[[1, 2], [2, 1], [2, 3], [3, 4], [4, 5], [5, 6], [6, 7], "
                "[7, 8], [8, 9], [9, 10]]"
            ],
            "topology.edges[1]: duplicate edge [1, 2] ignored",
        ),
        (["observer.k1=100"], "k1 < 4 k2 lambda_min(H) fails"),
        (["arms.velocity_limits=[-2.0, 2.0]"], "beyond the iiwa's hardware top speed"),
        (
            ["topology.leaders=[3]", "faults=[{type: leader_loss, arm: 3, at: 1.0}]"],
            "for 1 s <= t < 10 s arms [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] have no leader",
        ),
        (
            ["faults=[{type: link_down, edge: [1, 5], from: 0.0, to: 1.0}]"],
            "faults[0].edge: [1, 5] is never an edge of the graph; no effect",
        ),
        (["faults=[{type: leader_loss, arm: 1, at: 1.0}]"], "arm 1 is never a leader"),
        (
            ["trajectory.orientation={type: oscillate}"],
            "trajectory.orientation: not tracked under controller.task: position",
        ),
    ],
)
def test_unusual_choices_warn_once_and_pass(capsys, circle10_file, overrides, fragment):
    args = [item for o in overrides for item in ("--set", o)]
    code, out, err = _cli(capsys, "validate", str(circle10_file), *args)
    assert code == 0, err
    matching = [line for line in _warnings(err) if fragment in line]
    assert len(matching) == 1, err
    assert "valid" in out


# ----------------------------------------------------- the peak-speed check at the start


def _ray_speed(jac: np.ndarray, lo: np.ndarray, hi: np.ndarray, direction: np.ndarray) -> float:
    """max t such that J x = t n for some lo <= x <= hi (an LP in x and t)."""
    n = direction / np.linalg.norm(direction)
    result = linprog(
        c=np.r_[np.zeros(7), -1.0],
        A_eq=np.column_stack([jac, -n]),
        b_eq=np.zeros(3),
        bounds=[*zip(lo, hi, strict=True), (0, None)],
        method="highs",
    )
    assert result.status == 0
    return float(result.x[-1])


def test_the_worst_direction_speed_is_the_least_reachable_speed_of_the_lp():
    """No direction reaches less (150 random ones, by LP), and along the normals of the
    zonotope's facets, J_a x J_b, the LP reaches exactly that speed."""
    rng = np.random.default_rng(3)
    for _ in range(3):
        jac = 0.4 * rng.standard_normal((3, 7))
        lo, hi = -rng.uniform(0.1, 0.7, 7), rng.uniform(0.1, 0.7, 7)
        speed = worst_direction_speed_m_s(jac, lo, hi)
        assert speed > 0.05
        rays = [_ray_speed(jac, lo, hi, d) for d in rng.standard_normal((150, 3))]
        assert min(rays) >= speed * (1 - 1e-9)
        normals = [
            sign * np.cross(jac[:, a], jac[:, b])
            for a in range(7)
            for b in range(a + 1, 7)
            for sign in (1, -1)
        ]
        least = min(_ray_speed(jac, lo, hi, n) for n in normals)
        assert least == pytest.approx(speed, rel=1e-9)


def test_the_worst_direction_speed_of_a_flat_zonotope_is_zero():
    jac = np.zeros((3, 7))
    jac[:2] = np.random.default_rng(0).standard_normal((2, 7))
    assert worst_direction_speed_m_s(jac, -np.ones(7), np.ones(7)) == 0.0


def test_the_lone_arm_jacobians_are_the_scenes_up_to_the_base_yaw():
    s, _ = parse_scenario(load_raw("circle10"))
    scene = build_scene(scene_config(s))
    data = scene.make_data()
    in_scene = scene.flange_jacobians(data)
    lone = flange_jacobians(initial_joints_rad(s))
    assert np.allclose(
        np.linalg.svd(in_scene, compute_uv=False), np.linalg.svd(lone, compute_uv=False), atol=1e-12
    )
    # one rotation about z maps each lone arm's Jacobian onto the scene's
    for world, base in zip(in_scene, lone, strict=True):
        rot, *_ = np.linalg.lstsq(base.T, world.T, rcond=None)
        assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) and np.isclose(rot[2, 2], 1.0)


def test_runs_of_a_folder_that_is_not_there_is_bad_input(tmp_path, capsys):
    assert main(["runs", str(tmp_path / "nowhere")]) == 2
    _assert_one_error_line(capsys.readouterr().err, "runs: got", "expected a folder")
    assert main(["runs", str(tmp_path)]) == 0  # a folder with no runs: said, not an error


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["run"], "error: iiwa-coop run: the following arguments are required: scenario"),
        (["run", "s.yaml", "--bogus"], "error: iiwa-coop run: unrecognized arguments: --bogus"),
        (["sweep", "s.yaml", "--workers", "two"], "error: iiwa-coop sweep: argument --workers"),
        (["nosuch"], "error: iiwa-coop: argument command: invalid choice: 'nosuch'"),
        ([], "error: iiwa-coop: the following arguments are required: command"),
    ],
)
def test_a_command_line_error_is_one_line_naming_help(capsys, argv, fragment):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    captured = capsys.readouterr()
    (line,) = captured.err.splitlines()
    assert line.startswith(fragment) and line.endswith(" --help"), line
    assert "usage:" not in captured.err + captured.out


def test_compare_says_a_method_given_twice(capsys, circle10_file):
    args = ["compare", str(circle10_file), "--methods", "rnn,pinv,rnn", "--set", "duration=-1"]
    code, _, err = _cli(capsys, *args)
    assert code == 2
    assert _warnings(err) == ["warning: --methods: rnn given more than once; run once"], err
