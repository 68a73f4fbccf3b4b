# Cost against team size: ring graphs of N arms (every third arm a leader, 0.2 kg of
# payload per arm), physics, 2 s, the controller off (hold: the arms keep their joints) and
# the paper's RNN scheme (rnn). Their difference is the controller's cost; the realtime
# factor and the wall time per control period per arm are taken after the first period.
name: scale
base: ../scenarios/ring100.yaml
set: {duration: 2.0, output.video: false, output.plots: false}
grid:
  controller.method: [hold, rnn]
samples:
  - {arms.count: 2, payload.mass: 0.4, topology.leaders: [1]}
  - {arms.count: 5, payload.mass: 1.0, topology.leaders: [1, 4]}
  - {arms.count: 10, payload.mass: 2.0, topology.leaders: [1, 4, 7, 10]}
  - {arms.count: 20, payload.mass: 4.0, topology.leaders: [1, 4, 7, 10, 13, 16, 19]}
  - {arms.count: 50, payload.mass: 10.0, topology.leaders: [1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 34, 37, 40, 43, 46, 49]}
  - {arms.count: 100, payload.mass: 20.0, topology.leaders: [1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 34, 37, 40, 43, 46, 49, 52, 55, 58, 61, 64, 67, 70, 73, 76, 79, 82, 85, 88, 91, 94, 97, 100]}
seeds: 3
success: {status: completed}
keep: summary
metrics: [realtime_factor, period_cost_per_arm_ms, tracking_error_max_m, stretch_max_m]
