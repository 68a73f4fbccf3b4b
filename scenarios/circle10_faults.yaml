# circle10 (Sec. V-A) through a misbehaving network: what the paper's scheme does when
# messages are lost or late, a link and a leader fail, the sensors are noisy and a joint
# sticks. Everything else as scenarios/circle10.yaml. Compare with it:
#   iiwa-coop run scenarios/circle10.yaml && iiwa-coop run scenarios/circle10_faults.yaml
# Clearance: as circle10, the bases stand on a ring of 1.2 m (on the least ring, 0.97 m, arm
# 3's link 5 passes 21.7 mm into arm 4's link 3): every two arms keep 33 mm, every arm 12 mm
# from the hub, contacts on.
name: circle10_faults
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
faults:
  - {type: packet_loss, probability: 0.2}                   # every arm-to-arm message, all run
  - {type: link_down, edge: [4, 9], from: 2.0, to: 4.0}     # the graph stays connected
  - {type: delay, steps: 3, from: 4.0, to: 5.0}             # messages 3 periods late
  - {type: leader_loss, arm: 5, at: 6.0}                    # leaders 3, 8, 10 remain
  - {type: sensor_noise, std: 5.0e-5, from: 7.0, to: 8.0}   # m, on the measured flanges
  - {type: actuator_fault, arm: 2, joint: 1, from: 8.5, to: 9.0}   # a stuck joint
output: {dir: runs, video: true, plots: true}
