# expect: formation.delta0.*expected 4 rows
version: 1
name: bad
duration_s: 10.0
vehicles:
  count: 4
  initial_positions: [[0, 0], [1, 0], [0, 1], [1, 1]]
graph:
  topology: directed-ring
formation:
  type: tanh
  a: 0.25
  delta0: [[0, 0], [1, 1]]
  delta1: [[0, 0], [1, 1], [2, 2], [3, 3]]
controller: {k: 2.0, gamma: 3.0, c: 1.0}
observer: {type: luenberger, xi1: 6.0, xi2: 5.0}
