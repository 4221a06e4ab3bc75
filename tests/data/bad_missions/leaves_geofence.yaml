# expect: formation: the slot of vehicle 1 leaves the geofence at 17\.\d\d s \(20\.\d m, over safety\.geofence_radius_m \(20 m\)\)
version: 1
name: leaves_geofence
duration_s: 40.0
vehicles: {count: 4, initial_positions: [[3, 0], [0, 3], [-3, 0], [0, -3]]}
graph: {topology: complete}
formation: {type: constant, offsets: [[3, 0], [0, 3], [-3, 0], [0, -3]]}
reference: {type: constant, velocity: [1.0, 0.0]}
controller: {k: 1.0, gamma: 2.0, c: 1.0}
safety: {geofence_radius_m: 20.0}
