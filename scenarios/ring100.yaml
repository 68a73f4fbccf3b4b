# Scale: 100 arms on a ring graph, 30 of them leaders, carrying one ring-shaped payload
# around the paper's circle. Not in the paper; parameters as in circle10 (Sec. V-A) but
# joint bounds +-2 rad as in rhodonea6 (Sec. V-C).
# The start (not the paper's random one): every arm's flange faces the hub, level (joints 2, 4,
# 6 at 1.2, 1.0, 1.4 rad, the others 0), so its own spoke runs on from the flange, in front of
# link 5. From the paper's random start (0.1 randn + 1) some wrists face away and lay link 5
# along the arm's own spoke: arm 40's comes within 5.6 mm of it (validate: seeds 2 to 5
# put 3 to 7 arms within 10 mm of theirs). Now every two arms, and every arm and the
# payload, keep more than 50 mm (kinematic and physics, contacts on).
# About 0.85 x realtime on one core (README, Performance).
name: ring100
seed: 1
mode: physics
duration: 10.0
timestep: 0.001
control_dt: 0.001
arms:
  count: 100
  initial_joints: {values: [[0.0, 1.2, 0.0, 1.0, 0.0, 1.4, 0.0]]}
  joint_limits: [-2.0, 2.0]
  velocity_limits: [-0.7, 0.7]
payload: {mass: 20.0, grasp: point}
topology:
  graph: ring
  leaders: [1, 4, 7, 11, 14, 17, 21, 24, 27, 31, 34, 37, 41, 44, 47, 51, 54, 57, 61, 64,
            67, 71, 74, 77, 81, 84, 87, 91, 94, 97]
trajectory: {type: circle, radius: 0.1, period: 10.0, plane: xy}
observer: {k1: 5, k2: 20, k3: 20}
controller: {method: rnn, k: 10, alpha: 7, eps: 5.0e-5}
output: {dir: runs, video: true, plots: true}
