# The paper's circle (Sec. V-A, scenarios/circle10.yaml) with rigid grasps and the payload's
# orientation held: task: pose, every arm tracks its flange's full pose (docs/pose.md), the
# 6 x 7 QP (12). For the side-by-side with position-only control on the same rigid grasps:
# `--set controller.task=position`.
# As circle10 (the paper's parameters, this project's graph, k = 10, seed 1) except: rigid
# grasps, task: pose with k_r = 10, the start, and joint bounds of +-2 rad instead of the
# paper's +-1.5: with one redundant joint left, the paper's bounds make the QP (12) infeasible
# for 6485 of the 10000 periods from the paper's random start (measured, kinematic mode).
# The start: every flange faces the hub, level (joints 2, 4, 6 at 1.2, 1.0, 1.4 rad, the rest
# 0), so its own spoke runs on from the flange and link 5 stays behind it. From the paper's
# random start the pose task turns wrists back along their own spokes (48 mm into them) and
# arms 3 and 4 meet by 71 mm. Now every two arms keep more than 50 mm and every arm 12.1 mm
# from the payload (kinematic and physics, contacts on).
name: circle10_pose
seed: 1
mode: physics
duration: 10.0
timestep: 0.001
control_dt: 0.001
arms:
  count: 10
  initial_joints: {values: [[0.0, 1.2, 0.0, 1.0, 0.0, 1.4, 0.0]]}
  joint_limits: [-2.0, 2.0]
  velocity_limits: [-0.7, 0.7]
payload: {mass: 2.0, grasp: rigid}
topology:
  edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 7], [7, 8], [8, 9], [9, 10], [10, 1],
          [2, 7], [4, 9]]
  leaders: [3, 5, 8, 10]
trajectory: {type: circle, radius: 0.1, period: 10.0, plane: xy}
observer: {k1: 5, k2: 20, k3: 20}
controller: {method: rnn, task: pose, k: 10, k_r: 10, alpha: 7, eps: 5.0e-5}
output: {dir: runs, video: true, plots: true}
