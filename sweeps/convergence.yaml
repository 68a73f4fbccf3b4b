# Convergence from every start (docs/reachability.md): circle10 kinematic over 200 random initial poses,
# the paper's form against the joint-limit-aware options, from the paper's random start and
# from the reachable start (arms.initial_joints.reachable: docs/reachability.md). Success is
# what the paper reports: every QP (12) feasible and the tracking error within 1e-4 m over
# t >= 5 s. The last sample also makes the RNN (16) five times faster (eps 1e-5 s against the
# paper's 5e-5 s), so that it keeps up where a joint bound (12c) becomes active
# (docs/redundancy.md).
name: convergence
base: ../scenarios/circle10.yaml
set: {mode: kinematic, output.video: false, output.plots: false}
samples:
  - {controller.redundancy: min_norm, controller.infeasible: paper, arms.initial_joints.reachable: false}
  - {controller.redundancy: centring, controller.infeasible: least_squares, arms.initial_joints.reachable: false}
  - {controller.redundancy: min_norm, controller.infeasible: paper, arms.initial_joints.reachable: true}
  - {controller.redundancy: centring, controller.infeasible: least_squares, arms.initial_joints.reachable: true}
  - {controller.redundancy: centring, controller.infeasible: least_squares, arms.initial_joints.reachable: true, controller.eps: 1.0e-5}
seeds: 200
success: {status: completed, infeasible_steps: {le: 0}, tracking_error_max_m: {le: 1.0e-4}}
keep: summary
metrics: [tracking_error_max_m, infeasible_steps, lambda_abs_max, formation_error_max_m]
