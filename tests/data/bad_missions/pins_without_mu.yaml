# expect: controller.mu.*required
version: 1
name: bad
duration_s: 10.0
vehicles:
  count: 4
  initial_positions: [[0, 0], [1, 0], [0, 1], [1, 1]]
graph:
  topology: directed-ring
formation:
  type: constant
  shape: {kind: polygon, radius_m: 2.0}
controller: {k: 2.0, gamma: 3.0, c: 1.0}
observer: {type: luenberger, xi1: 6.0, xi2: 5.0}
reference: {type: constant, velocity: [0.5, 0], pins: [1, 3]}
