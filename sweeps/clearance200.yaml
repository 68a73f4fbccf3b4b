# Clearance over 200 starts: circle10 kinematic (seeds 0..199) from the reachable start with
# centring and least squares, without and with controller.avoidance (velocity-damper rows in
# each arm's QP (12), docs/avoidance.md). Every run measures its clearance with MuJoCo's
# distance query: how many runs bring two arms, or an arm and the payload, into each other
# (penetration_s > 0), and whether the tracking error stays within 1e-4 m over t >= 5 s.
# Measured on parts of it (docs/avoidance.md): with the reachable start's team step no two
# arms meet (0 of 30 seeds, 10 of 40 before it), but the hub's rim meets a wrist (link 5) on
# every seed (-30 to -10 mm), with or without the damper, whose rows are between arms only;
# tracking within 1e-4 m on all of them. The reachable start's search costs 15 to 120 s a
# run on this 2-core machine: the whole sweep takes hours.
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
