# rhodonea6 (Sec. V-C, switching topology) with physics: the formation feedback gain k
# against the joint actuators' velocity gain kv (N m s/rad): tracking against the strain
# on the payload (stretch of the flange distances, weld forces). 3 seeds each.
name: gains
base: ../scenarios/rhodonea6.yaml
set: {mode: physics, output.video: false, output.plots: false}
grid:
  controller.k: [5, 10, 20, 40]
  arms.actuator_kv: [30, 100, 300, 1000]
seeds: 3
success: {status: completed, tracking_error_max_m: {le: 1.0e-3}}
keep: summary
metrics: [tracking_error_max_m, stretch_max_m, weld_force_max_n, infeasible_steps]
