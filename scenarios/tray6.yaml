# Full-pose transport: six iiwa arms carry a tray (rigid grasps) around a circle
# of radius 0.1 m while it tilts +-0.2 rad about its long axis (x at t = 0, carried by the
# turn) and turns 0.5 rad about the vertical, in 10 s; two leaders hear the command.
# task: pose (docs/pose.md): every arm tracks its flange's full pose, the 6 x 7 QP (12).
# The payload is a 0.6 x 0.4 x 0.02 m box tray, 2 kg, the grasps on its rim.
# Chosen here: the start pose, the graph (a ring with one chord) and the leaders 1 and 4; the
# rhodonea6 case's bounds and alpha. The start: every flange faces the tray, level (joints 2,
# 4, 6 at 1.15, 1.05, 1.47 rad, the rest 0), so links 5 stay behind the rim.
# The former start (the tool pointing back over the tray) put links 5 48 mm into the tray
# from t = 0 and arms 4 and 5 89 mm into each other; the paper's 0.1 randn + 1 start needs
# joint 2 of arm 4 at 2.4 rad, beyond the +-2 rad bounds. Now every two arms keep more than
# 50 mm and every arm 21.7 mm from the tray (kinematic and physics, contacts on).
name: tray6
seed: 1
mode: physics
duration: 10.0
timestep: 0.001
control_dt: 0.001
arms:
  count: 6
  initial_joints: {values: [[0.0, 1.15, 0.0, 1.05, 0.0, 1.47, 0.0]]}
  joint_limits: [-2.0, 2.0]
  velocity_limits: [-0.7, 0.7]
payload: {mass: 2.0, grasp: rigid, shape: box, size: [0.6, 0.4, 0.02]}
topology:
  edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1], [1, 4]]
  leaders: [1, 4]
trajectory:
  type: circle
  radius: 0.1
  period: 10.0
  plane: xy
  orientation:
    - {type: waypoints, points: [{t: 10.0, axis_angle: [0.0, 0.0, 0.5]}]}
    - {type: oscillate, axis: [1.0, 0.0, 0.0], amplitude: 0.2, period: 5.0}
observer: {k1: 5, k2: 20, k3: 20}
controller: {method: rnn, task: pose, k: 10, k_r: 10, alpha: 10, eps: 5.0e-5}
output: {dir: runs, video: true, plots: true}
