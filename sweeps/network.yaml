# circle10 with physics through a lossy, late network: every arm-to-arm message is lost
# with the given probability, and every message arrives the given number of control
# periods (1 ms) late; 0 means no such fault. 4 s (metrics over t >= 2 s), 5 seeds each.
name: network
base: ../scenarios/circle10.yaml
set: {mode: physics, duration: 4.0, output.video: false, output.plots: false}
grid:
  faults.packet_loss.probability: [0, 0.1, 0.2, 0.4]
  faults.delay.steps: [0, 1, 3, 5]
seeds: 5
success: {status: completed, tracking_error_max_m: {le: 1.0e-3}}
keep: summary
metrics: [tracking_error_max_m, formation_error_max_m, stretch_max_m, weld_force_max_n]
