"""The live view: what a flight looks like in Foxglove, while it flies and in its record.

- `scene`: one tick's state -> a `foxglove.SceneUpdate` (vehicles, slots, trails, graph edges,
  geofence, active safety pairs). Pure: no clocks, no sockets.
- `status`: one tick's state -> plot-ready JSON (formation error, closest approach, reference
  estimate error, link health per vehicle) and the vehicles table.
- `painter`: the stateful writer-side piece (trails, modes, rates) that turns recorder items
  into those messages, off the control loop's hot path.
- `server`: the Foxglove WebSocket server (foxglove-sdk) that re-publishes every record message.
"""
