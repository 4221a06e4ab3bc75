# expect: formation \(shape 1\): slots of vehicles 1 and 2 are 0\.5 m apart from 10 s, closer than safety\.min_separation_m \(1 m\)
version: 1
name: slots_too_close
duration_s: 30.0
vehicles: {count: 3, initial_positions: [[0, 0], [0, 4], [0, 8]]}
graph: {topology: complete}
formation:
  type: piecewise
  blend_s: 5.0
  shapes:
    - {at_s: 0.0, offsets: [[0, -4], [0, 0], [0, 4]]}
    - {at_s: 10.0, offsets: [[0, -0.25], [0, 0.25], [0, 4]]}
controller: {k: 1.0, gamma: 2.0, c: 1.0}
safety: {min_separation_m: 1.0}
