# Sec. V-A of the paper: ten iiwa arms carry a payload around a circle of radius 0.1 m.
# Parameters from the paper (docs/paper.md): leaders 3, 5, 8, 10; eps = 5e-5; joint bounds
# +-1.5 rad; joint speed bounds +-0.7 rad/s; alpha = 7; k1, k2, k3 = 5, 20, 20; initial
# joints 0.1 * randn + 1; 10 s.
# Chosen here (the paper does not give them): the graph's edges (Fig. 1 shows the graph
# but not its edge list: we use a ring with two chords, connected, lambda_min(H) printed
# by `iiwa-coop validate`), the feedback gain k = 10, the circle's plane (horizontal) and
# start point (r_d(0) on the circle), the payload (2 kg, point grasps), and the seed of the
# initial joints. Seed 1 drives two arms' joints onto their +-1.5 rad bounds (the limits are
# exercised) while every QP (12) stays feasible. Seeds 0 and 4 push arm 10 (seed 0) into a
# pose where joints 4 and 6 sit on their bounds and no joint velocity inside the bounds
# gives the commanded task velocity: the QP is infeasible for about 2 s, the RNN's lambda
# winds up, and the tracking error reaches 1e-2 m. Try `--set seed=0` to see it.
# Clearance: the bases stand on a ring of 1.2 m, not the least ring that keeps them 0.6 m apart
# (0.97 m): there, arm 3's link 5 passes 21.6 mm into arm 4's link 3 at t = 5.25 s. On 1.2 m
# every two arms keep 33 mm and every arm 12 mm from the hub (kinematic and physics, contacts
# on), and the tracking error is as before (physics: 1.22e-4 m, was 1.25e-4 m).
name: circle10
seed: 1
mode: physics
duration: 10.0
timestep: 0.001
control_dt: 0.001
arms:
  count: 10
  initial_joints: {mean: 1.0, std: 0.1}
  ring_radius: 1.2
  joint_limits: [-1.5, 1.5]
  velocity_limits: [-0.7, 0.7]
payload: {mass: 2.0, grasp: point}
topology:
  edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 7], [7, 8], [8, 9], [9, 10], [10, 1],
          [2, 7], [4, 9]]
  leaders: [3, 5, 8, 10]
trajectory: {type: circle, radius: 0.1, period: 10.0, plane: xy}
observer: {k1: 5, k2: 20, k3: 20}
controller: {method: rnn, k: 10, alpha: 7, eps: 5.0e-5}
output: {dir: runs, video: true, plots: true}
