# The paper's scheme (circle10, Sec. V-A, kinematic) over 200 random initial poses
# (0.1 randn + 1 rad per joint, seeds 0..199), with the formation feedback off (k = 0) and
# on (k = 10, the scenario's gain): how often the team converges, and how badly it fails
# when it does not (an infeasible QP (12) winds the RNN up; see scenarios/circle10.yaml).
name: seeds200
base: ../scenarios/circle10.yaml
set: {mode: kinematic, output.video: false, output.plots: false}
grid:
  controller.k: [0, 10]
seeds: 200
success: {status: completed, tracking_error_max_m: {le: 1.0e-4}}
keep: summary
metrics: [tracking_error_max_m, formation_error_max_m, infeasible_steps, equality_residual_max]
