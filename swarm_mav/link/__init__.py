"""MAVLink at the edge: connection strings, masks, frames, and the link backends."""
