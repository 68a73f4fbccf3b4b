# Clearance over 200 starts: circle10 kinematic (seeds 0..199) from the reachable start with
# centring and least squares, without and with controller.avoidance (velocity-damper rows in
# each arm's QP (12) against the other arms, the payload and the pedestals;
# docs/avoidance.md). Every run measures its clearance with MuJoCo's distance query: how
# many runs bring two bodies into each other (penetration_s > 0), and whether the tracking
# error stays within 1e-4 m over t >= 5 s.
# Measured (docs/avoidance.md, about 16 minutes on 2 local workers): without avoidance 200
# of 200 runs put a wrist into the payload (-30.9 to -7.0 mm), tracking within 1e-4 m on
# all; with it none of the 200 interpenetrates (least 9.1 mm), and 176 of 200 track within
# 1e-4 m: the others pinch one arm between its wrist on its spoke and its upper arm on its
# pedestal, where the least-squares policy keeps the rows and gives up the path.
name: clearance200
base: ../scenarios/circle10.yaml
set:
  mode: kinematic
  arms.initial_joints.reachable: true
  controller.redundancy: centring
  controller.infeasible: least_squares
  output.video: false
  output.plots: false
grid:
  controller.avoidance:
    - null
    - {type: damper, safety_m: 0.012, influence_m: 0.10, xi: 1.0}
seeds: 200
success: {status: completed, penetration_s: {le: 0}, tracking_error_max_m: {le: 1.0e-4}}
keep: summary
metrics: [tracking_error_max_m, penetration_s, arm_clearance_min_m, arm_payload_clearance_min_m, infeasible_steps]
