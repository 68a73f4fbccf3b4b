"""Speed and step-halving accuracy of the RNN (16) on a realistic QP (12) sequence.

The QP sequence comes from a kinematic closed loop in the spirit of the circle case
(Sec. V-A): N arms (the lone arm model, which is the DH chain of the paper's Table 1) start at
``q = 0.1 randn + 1``, and each tracks a 0.1 m circle (10 s period) with
``u = v_d - k (p - p_d)``, k = 10, bounds (12c) at +-1.5 rad, +-0.7 rad/s, alpha = 7,
eps = 5e-5 s, a 1 ms control period and ``q += dt x``. (The observer is left out: it
changes u, not the cost of solving the QP.) A second circle, four times as fast, drives
some joints onto their speed bounds.

Run: ``python benchmarks/bench_rnn.py [--periods 2000]``.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.qp import ArmQPs
from iiwa_coop.control.rnn import ProjectionRNN
from iiwa_coop.world.arm import ARM_XML_PATH

EPS_S, DT_S, ALPHA, GAIN_K = 5e-5, 1e-3, 7.0, 10.0
ANGLE_MAX_RAD, SPEED_MAX_RAD_S = 1.5, 0.7
ARM = mujoco.MjModel.from_xml_path(str(ARM_XML_PATH))
ARM_DATA = mujoco.MjData(ARM)
FLANGE = ARM.site("attachment_site").id


def flange_pos_jac(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) flange positions and (N, 3, 7) translational Jacobians of the lone arm model
    (``assets/iiwa7/iiwa7.xml``, the DH chain of Table 1: tests/test_model.py)."""
    pos, jac = np.zeros((len(q), 3)), np.zeros((len(q), 3, ARM.nv))
    for i, q_i in enumerate(q):
        ARM_DATA.qpos[:] = q_i
        mujoco.mj_kinematics(ARM, ARM_DATA)
        mujoco.mj_comPos(ARM, ARM_DATA)
        pos[i] = ARM_DATA.site_xpos[FLANGE]
        mujoco.mj_jacSite(ARM, ARM_DATA, jac[i], None, FLANGE)
    return pos, jac


def qp_sequence(n_arms: int, n_periods: int, omega_rad_s: float, seed: int = 0) -> list[ArmQPs]:
    """Closed-loop kinematic run with the RNN; returns the QP of every period."""
    rng = np.random.default_rng(seed)
    q = 0.1 * rng.standard_normal((n_arms, 7)) + 1.0
    pos0, _ = flange_pos_jac(q)
    rnn = ProjectionRNN(n_arms, EPS_S)
    seq = []
    for k in range(n_periods):
        t = k * DT_S
        disp = 0.1 * np.array([np.cos(omega_rad_s * t) - 1.0, np.sin(omega_rad_s * t), 0.0])
        vel = 0.1 * omega_rad_s * np.array([-np.sin(omega_rad_s * t), np.cos(omega_rad_s * t), 0])
        pos, jac = flange_pos_jac(q)
        u = vel - GAIN_K * (pos - pos0 - disp)
        lo, hi = velocity_bounds(
            q, -ANGLE_MAX_RAD, ANGLE_MAX_RAD, -SPEED_MAX_RAD_S, SPEED_MAX_RAD_S, ALPHA
        )
        qps = ArmQPs(jac, u, lo, hi)
        seq.append(qps)
        q = q + DT_S * rnn.advance(qps, DT_S)
    return seq


def replay(seq: list[ArmQPs], step_s: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feed the recorded QPs to a fresh RNN; x per period, time per advance (s), steps."""
    rnn = ProjectionRNN(seq[0].jac.shape[0], EPS_S, step_s=step_s)
    xs, times, steps = [], [], []
    for qps in seq:
        t0 = time.perf_counter_ns()
        x = rnn.advance(qps, DT_S)
        times.append((time.perf_counter_ns() - t0) * 1e-9)
        xs.append(x.copy())
        steps.append(rnn.steps.mean())
    if rnn.held_arms:
        raise RuntimeError(f"{rnn.held_arms} arms reached the step cap")
    return np.array(xs), np.array(times), np.array(steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=2000)
    args = parser.parse_args()
    replay(qp_sequence(2, 5, 0.6), None)  # compile (cached) before timing
    for omega, label in ((2 * np.pi / 10.0, "circle, 10 s"), (2 * np.pi / 2.5, "circle, 2.5 s")):
        for n_arms in (10, 100):
            seq = qp_sequence(n_arms, args.periods, omega)
            x, times, steps = replay(seq, None)
            active = np.mean(
                [
                    (np.isclose(x_k, s.lo, 0, 1e-12) | np.isclose(x_k, s.hi, 0, 1e-12))
                    .any(1)
                    .mean()
                    for x_k, s in zip(x, seq, strict=True)
                ]
            )
            print(
                f"{label:14s} N = {n_arms:3d}: advance median {np.median(times) * 1e6:7.1f} us,"
                f" mean {times.mean() * 1e6:7.1f} us, p99 {np.quantile(times, 0.99) * 1e6:7.1f}"
                f" us, first {times[0] * 1e6:7.1f} us; steps/arm/period {steps.mean():.2f};"
                f" arms with a bound active {active:.0%}"
            )
        short = seq[:200]
        ref, _, _ = replay(short, None)
        for step_s in (DT_S / 4, DT_S / 8, DT_S / 16):
            x_a, _, _ = replay(short, step_s)
            x_b, _, _ = replay(short, step_s / 2)
            print(
                f"{label:14s} N = 100, 200 periods: max |x(step {step_s * 1e6:.1f} us) -"
                f" x(half)| = {np.abs(x_a - x_b).max():.1e}, vs no cap"
                f" {np.abs(x_a - ref).max():.1e} rad/s"
            )


if __name__ == "__main__":
    main()
