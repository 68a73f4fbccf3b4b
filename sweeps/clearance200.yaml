# Clearance over 200 starts: circle10 kinematic (seeds 0..199) from the reachable start with
# centring and least squares, as shipped, without and with controller.avoidance (velocity
# damper rows in each arm's QP (12), docs/avoidance.md). Every run measures its clearance
# with MuJoCo's distance query: how many runs bring two arms, or an arm and the payload,
# into each other (penetration_s > 0), and whether the damper keeps them apart and the
# tracking error within 1e-4 m over t >= 5 s.
name: clearance200
base: ../scenarios/circle10.yaml
set: {mode: kinematic, output.video: false, output.plots: false}
grid:
  controller.avoidance:
    - null
    - {type: damper, safety_m: 0.012, influence_m: 0.10, xi: 1.0}
seeds: 200
success: {status: completed, penetration_s: {le: 0}, tracking_error_max_m: {le: 1.0e-4}}
keep: summary
metrics: [tracking_error_max_m, penetration_s, arm_clearance_min_m, arm_payload_clearance_min_m, infeasible_steps]
