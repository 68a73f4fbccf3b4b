# Scale: 100 arms on a ring graph, 30 of them leaders, carrying one ring-shaped payload
# around the paper's circle. Not in the paper; parameters as in circle10 (Sec. V-A) but
# joint bounds +-2 rad as in rhodonea6 (Sec. V-C): with +-1.5 rad, two of the hundred
# random initial poses (arms 8 and 87) pin joints on their bounds and the QP (12) goes
# infeasible for 2.5 s (try --set "arms.joint_limits=[-1.5, 1.5]").
# About 0.85 x realtime on one core (README, Performance).
# Clearance: two arms keep 21.7 mm; arm 40's link 5 comes within 5.6 mm of the hub's spokes at
# t = 3.38 s (kinematic), short of the 10 mm safety distance.
name: ring100
seed: 1
mode: physics
duration: 10.0
timestep: 0.001
control_dt: 0.001
arms:
  count: 100
  initial_joints: {mean: 1.0, std: 0.1}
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
