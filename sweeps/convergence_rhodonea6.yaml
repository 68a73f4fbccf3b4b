# Convergence from every start (docs/reachability.md), rhodonea6 kinematic over 200 random initial poses
# (0.1 randn + 1): the paper's form against centring + least squares from the reachable
# start (arms.initial_joints.reachable: docs/reachability.md). Success as in convergence.yaml:
# every QP (12) feasible and the tracking error within 1e-4 m over t >= 5 s (across the
# topology switch at 5 s). The last sample with the faster RNN (eps 1e-5 s), as in
# convergence.yaml.
name: convergence_rhodonea6
base: ../scenarios/rhodonea6.yaml
set: {mode: kinematic, output.video: false, output.plots: false}
samples:
  - {controller.redundancy: min_norm, controller.infeasible: paper, arms.initial_joints.reachable: false}
  - {controller.redundancy: centring, controller.infeasible: least_squares, arms.initial_joints.reachable: true}
  - {controller.redundancy: centring, controller.infeasible: least_squares, arms.initial_joints.reachable: true, controller.eps: 1.0e-5}
seeds: 200
success: {status: completed, infeasible_steps: {le: 0}, tracking_error_max_m: {le: 1.0e-4}}
keep: summary
metrics: [tracking_error_max_m, infeasible_steps, lambda_abs_max, formation_error_max_m]
