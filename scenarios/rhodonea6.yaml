# Sec. V-C of the paper: six iiwa arms carry a payload along a rhodonea, and the
# communication topology switches at t = 5 s (Fig. 4a -> 4b): leaders 1, 3 before, 2, 6 after.
# Parameters from the paper (docs/paper.md): joint bounds +-2 rad; alpha = 10; k1, k2, k3 =
# 7, 20, 10; eps = 5e-5; 10 s; initial joints different per arm.
# Chosen here (not given in the paper): joint speed bounds +-0.7 rad/s; the rhodonea
# r = A cos(k phi) with A = 0.08 m, k = 2 (four petals), one turn in 10 s, horizontal;
# the edges of Fig. 4a (a ring) and Fig. 4b (two triangles joined by one edge);
# k = 10; payload 2 kg, point grasps; initial joints 1 + 0.1 randn from seed 1.
name: rhodonea6
seed: 1
mode: physics
duration: 10.0
timestep: 0.001
control_dt: 0.001
arms:
  count: 6
  initial_joints: {mean: 1.0, std: 0.1}
  joint_limits: [-2.0, 2.0]
  velocity_limits: [-0.7, 0.7]
payload: {mass: 2.0, grasp: point}
topology:
  edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]]
  leaders: [1, 3]
  switches:
    - at: 5.0
      edges: [[1, 3], [3, 5], [5, 1], [2, 4], [4, 6], [6, 2], [1, 2]]
      leaders: [2, 6]
trajectory: {type: rhodonea, amplitude: 0.08, k: 2, period: 10.0, plane: xy}
observer: {k1: 7, k2: 20, k3: 10}
controller: {method: rnn, k: 10, alpha: 10, eps: 5.0e-5}
output: {dir: runs, video: true, plots: true}
