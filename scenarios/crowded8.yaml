# Eight arms on a ring too small for the paper's scheme: they collide without avoidance.
# circle10's parameters (the paper's Sec. V-A) on eight arms, whose bases stand 0.6 m apart
# (the scene's least spacing, a ring of 0.78 m). With the paper's scheme (`--set
# controller.avoidance=null`), seed 1's arms start 56 mm or more apart, but the circle drives
# arm 3's link 5 into arm 4's link 3 from t = 2.7 s, 38 mm deep at t = 5.7 s (kinematic).
# With controller.avoidance (docs/avoidance.md) every arm adds velocity-damper rows to its
# QP (12) for its links within 10 cm of a neighbour's: the two links keep 11.9 mm (the
# damper's safety distance is 12 mm, 2 mm above physics.safety_distance, for the network's
# finite convergence), every arm 12.1 mm from the hub, and the tracking error over
# t >= 5 s is 1.5e-4 m (kinematic).
# The graph: a ring, leaders 1 and 5 (lambda_min(H) printed by `iiwa-coop validate`).
name: crowded8
seed: 1
mode: kinematic
duration: 10.0
timestep: 0.001
control_dt: 0.001
arms:
  count: 8
  initial_joints: {mean: 1.0, std: 0.1}
  joint_limits: [-1.5, 1.5]
  velocity_limits: [-0.7, 0.7]
payload: {mass: 2.0, grasp: point}
topology:
  edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 7], [7, 8], [8, 1]]
  leaders: [1, 5]
trajectory: {type: circle, radius: 0.1, period: 10.0, plane: xy}
observer: {k1: 5, k2: 20, k3: 20}
controller:
  method: rnn
  k: 10
  alpha: 7
  eps: 5.0e-5
  avoidance: {type: damper, safety_m: 0.012, influence_m: 0.10, xi: 1.0}
output: {dir: runs, video: true, plots: true}
