# expect: controller.k.*must be > 0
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
controller: {k: -1.0, gamma: 3.0, c: 1.0}
observer: {type: luenberger, xi1: 6.0, xi2: 5.0}
