"""The simulation loop: sense, control, actuate, step, record.

Two modes (``mode``):

- ``physics``: MuJoCo steps the welded scene; the joint-velocity command goes to velocity
  actuators, each arm's load torque (its share of the payload's weight through its own
  flange Jacobian, :meth:`~iiwa_coop.world.scene.Scene.load_torques_into`) to its load motors,
  and the arms are measured from MuJoCo every control period.
- ``kinematic``: as in the paper, the joint angles are integrated from the command,
  ``q <- q + x dt``, and MuJoCo only evaluates forward kinematics and Jacobians.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable

import mujoco
import numpy as np

from iiwa_coop.config import Scenario
from iiwa_coop.control.controller import (
    CompiledPeriods,
    CooperativeController,
    HoldController,
    RNNSolver,
    Sensing,
)
from iiwa_coop.errors import (
    ControllerError,
    IiwaCoopError,
    SimulationError,
    Terminated,
    UsageError,
)
from iiwa_coop.results.metrics import payload_world_pose
from iiwa_coop.results.outputs import DeferredSignals
from iiwa_coop.results.rollout import CLOSEST_KINDS, Closest, Rollout, completion_warnings
from iiwa_coop.run.assemble import RunPlan, assemble
from iiwa_coop.run.compiled import (
    CHUNK_PERIODS,
    CHUNK_ROOM,
    HANDED_OVER,
    MAX_JOINT_SPEED_RAD_S,
    PHYSICS_SERIES,
    ROW_HEAD,
    SENSING_FAILED,
    UNSURE_ROOM,
    AvoidancePeriods,
    FaultPeriods,
    LoopState,
    all_finite,
    all_within,
    c_api_ready,
    compile_pays,
    decide_unsure,
    fault_periods,
    fault_series,
    loop_state,
    recorded_arrays,
    recorded_names,
    run_periods,
    unsure_arms,
)
from iiwa_coop.world.arm import ARM_DOF
from iiwa_coop.world.clearance import Clearance, series_minima
from iiwa_coop.world.scene import Scene
from iiwa_coop.world.sensor import FlangeFit, Sensor

LOOPS = ("auto", "compiled", "reference")
Compiled = tuple[CompiledPeriods | None, LoopState, FaultPeriods, AvoidancePeriods | None]
"""What the compiled loop runs a run from: the controller's state (None: ``hold``), the
MuJoCo state, the faults and the damper rows (None: no ``controller.avoidance``)."""
LOOP_PARTS = ("mj_step", "sense", "command", "record", "actuate")


class _Recorder:
    """Preallocated arrays, one row per recorded control period, in the order of the
    first row's names. A row counts only once all of it is written, so an interruption
    mid-row leaves the earlier rows whole."""

    def __init__(self, n_rows: int) -> None:
        self.n_rows, self.rows = n_rows, 0
        self.arrays: dict[str, np.ndarray] = {}
        self._dests: list[np.ndarray] = []

    def record(self, names: list[str], values: list) -> None:
        """Write one row: ``values[k]`` of series ``names[k]`` (the same names every row)."""
        if not self.arrays:
            self.arrays = {
                k: np.zeros((self.n_rows, *np.shape(v)), np.asarray(v).dtype)
                for k, v in zip(names, values, strict=True)
            }
            self._dests = list(self.arrays.values())
        row = self.rows
        for dest, value in zip(self._dests, values, strict=True):
            dest[row] = value
        self.rows = row + 1

    def keep(self, n_rows: int) -> None:
        """Forget the rows after the first ``n_rows``."""
        self.rows = min(self.rows, n_rows)

    def series(self) -> dict[str, np.ndarray]:
        """The rows written: the arrays themselves when full, else copies of their heads
        (so a run stopped early does not hold its unused rows)."""
        if self.rows == self.n_rows:
            return dict(self.arrays)
        return {k: v[: self.rows].copy() for k, v in self.arrays.items()}


def _warning_count(data: mujoco.MjData) -> int:
    return int(data.warning.number.sum())


def _warning_names(scene: Scene, data: mujoco.MjData) -> str:
    """E.g. ``mjWARN_BADQACC x1 (last at arm 3 joint 2)``: where MuJoCo says it happened."""
    names = []
    for i in range(int(mujoco.mjtWarning.mjNWARNING)):
        if data.warning[i].number:
            where = _warning_place(scene, mujoco.mjtWarning(i), int(data.warning[i].lastinfo))
            names.append(f"{mujoco.mjtWarning(i).name} x{data.warning[i].number}{where}")
    return ", ".join(names)


def _warning_place(scene: Scene, kind: mujoco.mjtWarning, info: int) -> str:
    """The arm and joint of a bad-state warning's dof / qpos index (MuJoCo's lastinfo)."""
    index = {
        mujoco.mjtWarning.mjWARN_BADQACC: scene.dof_adr,
        mujoco.mjtWarning.mjWARN_BADQVEL: scene.dof_adr,
        mujoco.mjtWarning.mjWARN_BADQPOS: scene.qpos_adr,
    }.get(kind)
    if index is None:
        return ""
    hit = np.argwhere(index == info)
    if not len(hit):
        return " (last at the payload)"
    arm, joint = hit[0]
    return f" (last at arm {arm + 1} joint {joint + 1})"


class Simulation:
    """The state of one run of ``plan`` (:func:`~iiwa_coop.run.assemble.assemble`'s, whose
    parts it holds as attributes: ``scene``, ``trajectory``, ``schedule``, ``faults``,
    ``network``, ``controller``): the recorder, the MuJoCo state, and where it got to.

    ``part_times``, if given, is the public timing hook: every period adds its seconds in
    ``mj_step``, ``sense`` (measuring and checking the state), ``command`` (the
    controller), ``record`` (a row, or counting an unrecorded infeasible period) and
    ``actuate`` (checking the command, writing it to the actuators or integrating it).

    A period is :meth:`sense_period`, the controller's command, then :meth:`finish_period`:
    the run (:meth:`advance`) and the environments of :mod:`iiwa_coop.envs` (which take the
    command from their agents, ``controller`` then standing for them) share these two
    halves. The plan's controller is reset here, on the first sensing.

    ``loop``: ``compiled`` runs the periods after the first through the compiled loop
    (:mod:`iiwa_coop.run.compiled`) where it covers the run and ``part_times`` is not
    asked for, the same periods to the bit; ``auto`` does so where the compiled loop is in
    numba's cache already or the run is long enough to win its compile back
    (:func:`~iiwa_coop.run.compiled.compile_pays`); ``reference``: every period here, in
    Python. ``periods_compiled`` counts those the compiled loop ran."""

    def __init__(
        self, plan: RunPlan, part_times: dict[str, float] | None = None, loop: str = "auto"
    ) -> None:
        if loop not in LOOPS:
            raise UsageError("loop", loop, f"one of {', '.join(LOOPS)}")
        self.plan, self.loop = plan, loop
        self.s = s = plan.scenario
        self.scene, self.trajectory, self.schedule = plan.scene, plan.trajectory, plan.schedule
        self.faults, self.network, self.controller = plan.faults, plan.network, plan.controller
        self.data = self.scene.make_data()
        self.physics = s.mode == "physics"
        self.n_control = round(s.duration / s.control_dt)
        every = s.output.record_every
        self.rec = _Recorder((self.n_control + every - 1) // every)
        n_arms = self.scene.n_arms
        self.sensor = Sensor(self.scene, self.data, MAX_JOINT_SPEED_RAD_S)
        pose = s.controller.task == "pose"  # the flanges' rotations and 6 x 7 Jacobians too
        self.sensing = Sensing(
            np.zeros((n_arms, ARM_DOF)),
            np.zeros((n_arms, 3)),
            np.zeros((n_arms, 6 if pose else 3, ARM_DOF)),
            np.zeros((n_arms, 3, 3)) if pose else None,
            self.data.xpos[self.scene.payload_body_id].copy(),
            np.zeros(7) if s.controller.avoidance is not None else None,
        )
        self._flange_fit: FlangeFit | None = None  # the kinematic payload pose, from t = 0
        self._qvel, self._weld_gap, self._weld_force = (
            np.zeros((n_arms, ARM_DOF)),
            np.zeros(n_arms),
            np.zeros(n_arms),
        )
        self._weld_wrench, self._internal = np.zeros((n_arms, 6)), np.zeros((n_arms, 6))
        self._ee_quat = np.zeros((n_arms, 4))
        body = self.scene.payload_body_id
        self._payload_pos, self._payload_quat = self.data.xpos[body], self.data.xquat[body]
        self._ctrl = _actuator_rows(self.scene, self.data, self.scene.actuator_ids, 0)
        self._load_ctrl = _actuator_rows(
            self.scene, self.data, self.scene.load_actuator_ids, self.scene.actuator_ids.size
        )
        self.part_times = part_times
        if part_times is not None:
            for part in LOOP_PARTS:
                part_times.setdefault(part, 0.0)
        self._names: list[str] = []
        self.q_kin = plan.start_joints_rad.copy()
        self.scene.set_arm_joints(self.data, self.q_kin)
        sensing = self.sensing
        self.sensor.sense(sensing.q, sensing.ee_pos, sensing.jac, False, sensing.ee_rot)  # step 0
        self.controller.reset(sensing)
        self._seen = sensing
        self.step = 0
        self.unrecorded_infeasible = 0
        self.first_period_done: float | None = None
        self.periods_compiled = 0
        self._compiled: Compiled | None = None
        self._flip = 0  # the compiled loop's: the controller's work set the next period writes

    def run(
        self,
        progress: Callable[[float, float], None] | None,
        wall0: float,
        signals: DeferredSignals,
    ) -> None:
        dt, every = self.s.control_dt, self.s.output.record_every
        step = 0
        while step < self.n_control:
            self.step = step
            if signals.pending:  # a stop lands here, between two whole periods or chunks
                signals.deliver()
            if self._compiled is None:
                self.advance(step, step % every == 0)
                step += 1
            else:
                step = self._run_compiled(step)
            if step == 1:
                self.first_period_done = time.perf_counter()
                self._compiled = self._compiled_setup()
            if progress is not None and (step - 1) % CHUNK_PERIODS == 0:
                progress((step - 1) * dt, time.perf_counter() - wall0)
        self.step = self.n_control
        if progress is not None:
            progress(self.n_control * dt, time.perf_counter() - wall0)
        if self.physics and _warning_count(self.data):
            t_end = self.n_control * dt
            raise SimulationError(f"MuJoCo warning: {_warning_names(self.scene, self.data)}", t_end)

    def _compiled_setup(self) -> Compiled | None:
        """What the compiled loop runs this run's next periods from, after its first (no
        controller's state for ``hold``); None where it does not cover the run (it then
        takes this loop)."""
        sensing, controller = self.sensing, self.controller
        pose = sensing.ee_rot is not None
        if (
            self.loop == "reference"
            or self.part_times is not None
            or not (
                isinstance(controller, CooperativeController) or type(controller) is HoldController
            )
        ):
            return None
        periods = None
        if isinstance(controller, CooperativeController):
            periods = controller.compiled_periods(self.s.control_dt, CHUNK_ROOM)
            if periods is None:
                return None
        mailed = periods is not None and periods.network.mailed
        avoid = self._avoidance_periods()
        expected = recorded_names(
            pose, self.physics, fault_series(self.faults, mailed), periods is not None,
            avoid is not None,
        )  # fmt: skip
        if tuple(self._names) != expected:
            return None
        self._flip = 0 if periods is None else periods.flip
        actuators = (self._ctrl, self._load_ctrl)
        steps = self.s.steps_per_control if self.physics else 1
        state = loop_state(self.scene, self.data, sensing, self.physics, steps, actuators)
        compiled = periods, state, fault_periods(self.faults, self.scene.n_arms), avoid
        room = 0 if periods is None else UNSURE_ROOM
        slots = None if avoid is None else avoid.rows.b.shape[1]
        self._unsure = unsure_arms(sensing.jac.shape[1], room, slots)
        if self.loop == "auto" and not compile_pays(self.n_control, self._chunk(compiled, 1)):
            return None
        if not c_api_ready():
            return None
        return compiled

    def _avoidance_periods(self) -> AvoidancePeriods | None:
        """The damper rows as the compiled loop senses them, or None without
        ``controller.avoidance`` (the controller's
        :meth:`~iiwa_coop.control.controller.CooperativeController.compiled_periods`
        declines where the rows are not the loop's to sense)."""
        controller = self.controller
        avoidance = getattr(controller, "avoidance", None)
        if avoidance is None or avoidance.compiled is None:
            return None
        assert isinstance(controller, CooperativeController)
        mu = controller.solver.row_multipliers(avoidance.ineq.b.shape)
        assert mu is not None and self.sensing.payload_pose is not None
        fit = self._flange_fit
        fit_arrays = (np.zeros((0, 3)), np.zeros(3), np.zeros(9))
        if fit is not None:
            fit_arrays = (fit.start, fit.offset, fit.home_rot)
        pose = self.sensing.payload_pose
        adr = self.scene.payload_qpos_adr
        return AvoidancePeriods(avoidance.compiled, mu, pose, adr, fit_arrays)

    def _chunk(self, compiled: Compiled, first: int) -> tuple:
        """The arguments of :func:`~iiwa_coop.run.compiled.run_periods` for the periods from
        ``first`` to the next progress point (or the path's sampled block's end)."""
        periods, state, faults, avoid = compiled
        path = self.trajectory.block(first)
        pose = getattr(self.controller, "pose", None)
        reference = path if pose is None else pose.block(first, self.s.control_dt)
        last = (first // CHUNK_PERIODS + 1) * CHUNK_PERIODS
        for block_first, block, _ in (path, reference):
            last = min(last, block_first + len(block) - 1)
        rec = recorded_arrays(self.rec.arrays, self.scene.n_arms)
        return (
            first, min(last, self.n_control - 1), self.s.control_dt,
            min(self.s.output.record_every, self.n_control), self.rec.rows,
            self._flip, self.q_kin, path, reference, state,
            periods, None if periods is None else periods.pose, rec, faults, self._unsure, avoid,
        )  # fmt: skip

    def _run_compiled(self, first: int) -> int:
        """Periods from ``first`` to the next progress point through the compiled loop; a
        period it hands over is ended here. Returns the next period to run."""
        assert self._compiled is not None
        periods, _, faults, _ = self._compiled
        s, controller = self.s, self.controller
        chunk = self._chunk(self._compiled, first)
        last = chunk[1]
        if isinstance(controller, CooperativeController):
            assert periods is not None
            in_force = periods.network.topology[: last - first + 1]
            controller.network.topologies_into(in_force, first, s.control_dt)
        if self.faults is not None:
            self.faults.draw_ahead(faults.table, first, last)
        how, k, self._flip, self.rec.rows = run_periods(*chunk)
        if self._unsure.kept[0]:
            infeasible = self.rec.arrays["infeasible"]
            self.unrecorded_infeasible += decide_unsure(self._unsure, infeasible)
        if self.faults is not None:  # the draws of the periods that ran, no more
            self.faults.spend(first, k if how == HANDED_OVER else k - 1)
        self.periods_compiled += k - first
        self.step = k
        if isinstance(controller, CooperativeController) and (how == HANDED_OVER or k > first):
            assert periods is not None
            controller.resume(periods, self._flip, self.sensing.jac)
        if how == HANDED_OVER:
            self._end_handed_over(k, periods, faults)
            return k + 1
        if how == SENSING_FAILED:  # (mj_step1 ran) its checks fail here: SimulationError
            self._sense(k * s.control_dt)
            self._compiled = None  # else the reference loop runs the period
        return k

    def _end_handed_over(
        self, step: int, periods: CompiledPeriods | None, faults: FaultPeriods
    ) -> None:
        """End period ``step``, whose sensing (and controller, but for ``hold``) the
        compiled loop ran, as this loop ends its own: what the arms measured (sensor
        noise), the command, then :meth:`finish_period`."""
        s = self.s
        if self.faults is not None and self.faults.has_sensor:
            self._seen = self.sensing.moved(faults.seen.copy())
        if periods is None:  # hold
            cmd = self.controller.command(step * s.control_dt, self._seen, s.control_dt)
        else:  # the controller's period ran compiled
            cmd = periods.x
        self.finish_period(step, cmd, step % s.output.record_every == 0)

    def advance(self, step: int, record: bool = False) -> np.ndarray:
        """One control period: sense, check, command, (record,) actuate, step. Returns the
        joint-velocity target that went to the arms."""
        seen = self.sense_period(step)
        t2 = time.perf_counter()
        cmd = self.controller.command(step * self.s.control_dt, seen, self.s.control_dt)
        if self.part_times is not None:
            self.part_times["command"] += time.perf_counter() - t2
        return self.finish_period(step, cmd, record)

    def sense_period(self, step: int) -> Sensing:
        """The first half of period ``step``: the state's kinematics (physics), then the
        arms measured and checked; returns what the controller sees (sensor faults
        applied). SimulationError if the state is bad."""
        times = self.part_times
        t0 = time.perf_counter()
        if self.physics:
            mujoco.mj_step1(self.scene.model, self.data)
        t1 = time.perf_counter()
        sensing = self._sense(step * self.s.control_dt)
        self._seen = sensing if self.faults is None else self._measured(step, sensing)
        if times is not None:
            times["mj_step"] += t1 - t0
            times["sense"] += time.perf_counter() - t1
        return self._seen

    def finish_period(self, step: int, cmd: np.ndarray, record: bool = False) -> np.ndarray:
        """The second half of period ``step``, after :meth:`sense_period`: the joint-velocity
        command ``cmd`` (N, 7) (record,) checked, actuated (actuator faults applied) and
        stepped over the period. Returns the target that went to the arms."""
        s, scene, data, times = self.s, self.scene, self.data, self.part_times
        t_s = step * s.control_dt
        clock = time.perf_counter
        t3 = clock()
        target = cmd if self.faults is None else self._actuated(step, cmd)
        if record:
            self._record(step, t_s, self._seen, cmd, target)
        else:
            self._count_unrecorded()
        t4 = clock()
        if not all_finite(cmd):
            _check_command(cmd, t_s)
        if not (self.physics or all_within(target, MAX_JOINT_SPEED_RAD_S)):
            _check_kinematic_speed(target, t_s)  # the targets are the joints' speeds here
        if self.physics:
            self._ctrl[:] = target
            self.scene.load_torques_into(self.sensing.jac, self._load_ctrl)
            t5 = clock()
            mujoco.mj_step2(scene.model, data)
            for _ in range(s.steps_per_control - 1):
                mujoco.mj_step(scene.model, data)
        else:
            self.q_kin = self.q_kin + target * s.control_dt
            scene.set_arm_joints(data, self.q_kin)
            t5 = clock()
        if times is not None:
            times["mj_step"] += clock() - t5
            times["record"] += t4 - t3
            times["actuate"] += t5 - t4
        return target

    def _sense(self, t_s: float) -> Sensing:
        """Measure the arms into ``self.sensing``; SimulationError if the state is bad."""
        sensing = self.sensing
        if self.sensor.sense(sensing.q, sensing.ee_pos, sensing.jac, self.physics, sensing.ee_rot):
            _check_state(sensing, self.scene, self.data, t_s, self.physics)
            raise SimulationError("the measured state failed a check", t_s)
        if sensing.payload_pose is not None:
            self._sense_payload_pose(sensing.payload_pose, sensing.ee_pos)
        return sensing

    def _sense_payload_pose(self, out: np.ndarray, ee_pos: np.ndarray) -> None:
        """The payload's pose (7,) into ``out``: the simulated one in physics mode; in
        kinematic mode the rigid fit of the grasp points to the flanges, as the run's
        clearance and video pose it (:class:`FlangeFit`)."""
        adr = self.scene.payload_qpos_adr
        if self.physics:
            out[:] = self.data.qpos[adr : adr + 7]
            return
        if self._flange_fit is None:  # the flanges at t = 0 are the grasp points
            self._flange_fit = FlangeFit(ee_pos, self.scene.model.key("home").qpos[adr : adr + 7])
        self._flange_fit.pose_into(ee_pos, out)

    def _count_unrecorded(self) -> None:
        """Infeasible periods that no recorded row holds, so that none goes uncounted."""
        infeasible = self.controller.telemetry().get("infeasible")
        if infeasible is not None and infeasible.any():
            self.unrecorded_infeasible += 1

    def _measured(self, step: int, sensing: Sensing) -> Sensing:
        assert self.faults is not None
        noise = self.faults.sensor_noise(step)
        if noise is None:
            return sensing
        return sensing.moved(sensing.ee_pos + noise)

    def _actuated(self, step: int, cmd: np.ndarray) -> np.ndarray:
        assert self.faults is not None
        stuck = self.faults.stuck_joints(step)
        return cmd if stuck is None else np.where(stuck, 0.0, cmd)

    def _record(
        self, step: int, t_s: float, seen: Sensing, cmd: np.ndarray, target: np.ndarray
    ) -> None:
        """One row: what was measured and commanded, the path, the controller's signals,
        the physics' and the faults'."""
        d_0, v_d = self.trajectory.at_step(step)
        telemetry = self.controller.telemetry()
        values = [t_s, self.sensing.q, cmd, self.sensing.ee_pos, d_0, v_d, *telemetry.values()]
        values.append(self.sensor.flange_quats(self._ee_quat))
        if self.physics:
            self.sensor.physics_signals(self._qvel, self._weld_gap, self._weld_force)
            self.sensor.weld_wrenches(self._weld_wrench, self._internal)
            values += [
                self._qvel,
                self._payload_pos,
                self._payload_quat,
                self._weld_gap,
                self._weld_force,
                self._weld_wrench,
                self._internal,
                self.scene.contact_force_max_n(self.data),
            ]
        extra = {} if self.faults is None else self._fault_signals(step, seen, target)
        values += extra.values()
        if not self._names:
            self._names = [*ROW_HEAD, *telemetry, "ee_quat"]
            self._names += PHYSICS_SERIES if self.physics else ()
            self._names += extra
        self.rec.record(self._names, values)

    def _fault_signals(self, step: int, seen: Sensing, target: np.ndarray) -> dict:
        faults = self.faults
        assert faults is not None
        row = {"fault_active": faults.active(step)}
        if self.network is not None:
            row |= self.network.telemetry()
        if faults.has_sensor:
            row["ee_pos_measured"] = seen.ee_pos
        if faults.has_actuator:
            row["joint_vel_target"] = target
        return row

    @property
    def step_cap_periods(self) -> int | None:
        """The periods so far in which an arm's RNN (16) reached its step cap
        (:attr:`~iiwa_coop.control.controller.RNNSolver.step_cap_periods`, or a plug-in
        team's, :class:`~iiwa_coop.arms.team.ArmTeam`); None for a controller without the
        RNN."""
        solver = getattr(self.controller, "solver", None)
        if isinstance(solver, RNNSolver):
            return solver.step_cap_periods
        return getattr(self.controller, "step_cap_periods", None)

    def controller_failure(self, err: Exception) -> str:
        """Why the controller could not go on: a joint so far past its bound that the
        speed bounds (12c) are empty, or else (and always for a per-arm controller's own
        failure, :class:`~iiwa_coop.errors.ControllerError`) the error itself."""
        q = self.data.qpos[self.scene.qpos_adr] if self.physics else self.q_kin
        lo, hi = self.s.arms.joint_limits
        excess = np.maximum(q - hi, lo - q)
        arm, joint = np.unravel_index(int(np.argmax(excess)), excess.shape)
        t_s = self.step * self.s.control_dt
        if excess[arm, joint] <= 0 or isinstance(err, ControllerError):  # a plug-in's own
            return f"t = {t_s:.4f} s: the controller cannot go on: {err}"
        return (
            f"t = {t_s:.4f} s: arm {arm + 1} joint {joint + 1} is at {q[arm, joint]:.4f} rad, "
            f"{excess[arm, joint]:.4f} rad outside arms.joint_limits [{lo}, {hi}], where the "
            f"joint-speed bounds (12c) are empty: the controller cannot go on"
        )


def simulate(
    run: RunPlan | Scenario,
    scene: Scene | None = None,
    progress: Callable[[float, float], None] | None = None,
    part_times: dict[str, float] | None = None,
    loop: str = "auto",
    signals: DeferredSignals | None = None,
    clearance_series: bool = True,
) -> Rollout:
    """Run ``run``: a plan (:func:`~iiwa_coop.run.assemble.assemble`'s), or a scenario, which
    is assembled here first (on ``scene`` if given; a plan holds its own). Never raises for a
    divergence or an interruption: SIGINT and SIGTERM (also while a scenario is assembled)
    stop the run between two control periods, through the handlers in place (see
    :class:`~iiwa_coop.results.outputs.DeferredSignals`). The Rollout then holds what was
    recorded up to that point, with its status and message: an interrupted run the rows of
    the ``control_steps`` periods it finished, a diverged one also the row of the period
    whose command was not finite; a stop after the last period, while the rollout is put
    together, makes it interrupted with every row kept. Bad input found while assembling (a
    scene MuJoCo cannot compile) raises ConfigError. ``part_times``: the loop's timing hook
    (:class:`Simulation`), seconds per part summed over the periods; ``loop``: the
    compiled loop where it covers the run (``auto``), or the reference loop; ``signals``:
    where the stops are held (default: this thread's SIGINT and SIGTERM handlers;
    :func:`~iiwa_coop.run.batch.run_batch` hands each run its own); ``clearance_series``:
    whether the clearance of every recorded period goes into the series (else only its
    minima, :attr:`~iiwa_coop.results.rollout.Rollout.clearance`, are measured: a sweep's
    ``keep: summary``)."""
    if isinstance(run, RunPlan) and scene is not None:
        raise UsageError("simulate(scene=...)", "with a plan", "no scene: a plan holds its own")
    s = run.scenario if isinstance(run, RunPlan) else run
    if loop not in LOOPS:
        raise UsageError("simulate(loop=...)", loop, f"one of {', '.join(LOOPS)}")
    rollout = Rollout(s, {})
    wall0 = time.perf_counter()
    sim: Simulation | None = None
    if signals is None:
        signals = DeferredSignals()
    try:
        with signals:
            plan = run if isinstance(run, RunPlan) else assemble(run, scene=scene)
            sim = Simulation(plan, part_times, loop)
            sim.run(progress, wall0, signals)
    except SimulationError as err:
        rollout.status, rollout.message = "diverged", str(err)
    except (IiwaCoopError, np.linalg.LinAlgError, FloatingPointError) as err:
        if sim is None:
            raise  # bad input found while building
        rollout.status, rollout.message = "diverged", sim.controller_failure(err)
    except KeyboardInterrupt as err:
        t_s = 0.0 if sim is None else sim.step * s.control_dt
        _stopped(rollout, err, signals.delivered, t_s, wall0)
        if sim is None:
            return rollout
        every = s.output.record_every
        sim.rec.keep((sim.step + every - 1) // every)  # not the row of the unfinished period
    assert sim is not None  # a failure while building raised or returned above
    with DeferredSignals() as after:  # a stop while the rollout is put together: its status
        _put_together(rollout, sim, wall0, clearance_series)
        if after.pending and rollout.status != "interrupted":
            rollout.status = "interrupted"
            rollout.stop_signal = "SIGTERM" if after.pending == signal.SIGTERM else "SIGINT"
            rollout.message = f"interrupted by {rollout.stop_signal} after the simulation loop"
        after.pending = 0
        rollout.warnings = completion_warnings(rollout)
    return rollout


def _put_together(rollout: Rollout, loop: Simulation, wall0: float, clearance_series: bool) -> None:
    """What ``loop`` recorded and measured into ``rollout``, with the clearance (its series
    if ``clearance_series``, else its minima only)."""
    rollout.control_steps = loop.step
    rollout.wall_time_s = time.perf_counter() - wall0
    if loop.first_period_done is not None:
        rollout.startup_s = loop.first_period_done - wall0
    rollout.mujoco_warnings = _warning_count(loop.data)
    rollout.series = loop.rec.series()
    rollout.scene = loop.scene
    pose = getattr(loop.controller, "pose", None)  # controller.task: pose
    rollout.grasp_lever_m = None if pose is None else pose.lever.copy()
    rollout.schedule = loop.schedule
    rollout.unrecorded_infeasible_periods = loop.unrecorded_infeasible
    rollout.step_cap_periods = loop.step_cap_periods
    record_clearance(rollout, loop.scene, clearance_series)


def record_clearance(rollout: Rollout, scene: Scene, series: bool = True) -> None:
    """The clearance of every recorded period (:class:`~iiwa_coop.world.clearance.Clearance`
    on the recorded joints and payload pose: in kinematic mode the payload moved with the
    flanges, as the video shows it): with ``series``, its series into ``rollout.series``;
    the smallest per kind of pair into ``rollout.clearance`` (without ``series``, from
    :meth:`~iiwa_coop.world.clearance.Clearance.minima`, the same to the bit) and the
    closest approach per kind into ``rollout.closest``."""
    if not rollout.series:
        return
    clearance = Clearance(scene)
    qpos = recorded_qpos(rollout, scene)
    if series:
        names = ("arm_clearance_m", "arm_payload_clearance_m", "arm_pedestal_clearance_m")
        rows = clearance.measure_rows(qpos)
        rollout.series |= dict(zip(names, rows, strict=True))
        rollout.series["arm_pairs"] = clearance.arm_pairs + 1
        rollout.clearance = series_minima(rows, clearance.horizon_m)
    else:
        rollout.clearance = clearance.minima(qpos)
    minima = rollout.clearance
    geoms = (clearance.arm_arm_geoms, clearance.arm_payload_geoms, clearance.arm_pedestal_geoms)
    for kind, smallest, at, closest_geoms in zip(
        CLOSEST_KINDS, minima.min_m, minima.at, geoms, strict=True
    ):
        if at is None or smallest is None:
            continue
        row, col = at
        clearance.measure(qpos[row])
        g1, g2 = closest_geoms[col]
        arms = clearance.arm_pairs[col] + 1 if kind == "arm" else [col + 1]
        rollout.closest[kind] = Closest(
            smallest,
            float(rollout.series["t"][row]),
            tuple(int(a) for a in arms),
            (clearance.link_name(g1), clearance.link_name(g2)),
        )


def recorded_qpos(rollout: Rollout, scene: Scene) -> np.ndarray:
    """(T, nq) the scene's qpos of each recorded row: the payload's pose, the arms' joints."""
    series = rollout.series
    rows = len(series["t"])
    qpos = np.tile(scene.model.key("home").qpos, (rows, 1))
    pos, quat = payload_world_pose(rollout, scene)
    adr = scene.payload_qpos_adr
    qpos[:, adr : adr + 3], qpos[:, adr + 3 : adr + 7] = pos, quat
    qpos[:, scene.qpos_adr.ravel()] = series["q"].reshape(rows, -1)
    return qpos


def _stopped(
    rollout: Rollout, err: KeyboardInterrupt, signum: int, t_s: float, wall0: float
) -> Rollout:
    """Mark ``rollout`` interrupted by ``err``, raised for signal ``signum`` (0: raised
    directly, which counts as SIGINT unless it is :class:`~iiwa_coop.errors.Terminated`)."""
    rollout.status = "interrupted"
    sigterm = signum == signal.SIGTERM or isinstance(err, Terminated)
    rollout.stop_signal = "SIGTERM" if sigterm else "SIGINT"
    rollout.message = f"interrupted by {type(err).__name__} at t = {t_s:.3f} s"
    rollout.wall_time_s = time.perf_counter() - wall0
    return rollout


def _actuator_rows(scene: Scene, data: mujoco.MjData, ids: np.ndarray, first: int) -> np.ndarray:
    """``data.ctrl`` of the actuators ``ids`` as (N, 7) rows, a view: the scenes built here
    have the velocity servos first, then the load motors, each in arm order."""
    if (
        not np.array_equal(ids.ravel(), first + np.arange(ids.size))
        or data.ctrl.size != 2 * scene.actuator_ids.size
    ):
        raise IiwaCoopError("the scene's actuators are not the arms' joints in arm order")
    return data.ctrl[first : first + ids.size].reshape(ids.shape)


def _check_command(cmd: np.ndarray, t_s: float) -> None:
    if not np.isfinite(cmd).all():
        arm, joint = np.argwhere(~np.isfinite(cmd))[0]
        raise SimulationError(f"NaN in the command of arm {arm + 1} joint {joint + 1}", t_s)


def _check_kinematic_speed(target: np.ndarray, t_s: float) -> None:
    speed = np.abs(target)
    arm, joint = np.unravel_index(int(np.argmax(speed)), speed.shape)
    raise SimulationError(
        f"state exploded: arm {arm + 1} joint {joint + 1} commanded {speed.max():.1f} rad/s "
        f"(the kinematic joints move at their targets; beyond {MAX_JOINT_SPEED_RAD_S:g})",
        t_s,
    )


def _check_state(
    sensing: Sensing, scene: Scene, data: mujoco.MjData, t_s: float, physics: bool
) -> None:
    """The measured state, before the controller sees it: finite, no MuJoCo warning, no
    joint faster than MAX_JOINT_SPEED_RAD_S."""
    if not (np.isfinite(sensing.q).all() and np.isfinite(sensing.ee_pos).all()):
        finite = np.isfinite(sensing.q).all(axis=1) & np.isfinite(sensing.ee_pos).all(axis=1)
        arm = int(np.argmin(finite))
        raise SimulationError(f"NaN in the measured state of arm {arm + 1}", t_s)
    if not physics:
        return
    if data.warning.number.any():
        raise SimulationError(f"MuJoCo warning: {_warning_names(scene, data)}", t_s)
    if np.abs(data.qvel).max() > MAX_JOINT_SPEED_RAD_S:
        speed = np.abs(data.qvel[scene.dof_adr])
        if speed.max() <= MAX_JOINT_SPEED_RAD_S:
            raise SimulationError(
                f"state exploded: the payload's velocity passed {MAX_JOINT_SPEED_RAD_S:g} "
                "m/s or rad/s",
                t_s,
            )
        arm, joint = np.unravel_index(speed.argmax(), speed.shape)
        raise SimulationError(
            f"state exploded: arm {arm + 1} joint {joint + 1} at {speed.max():.1f} rad/s", t_s
        )
