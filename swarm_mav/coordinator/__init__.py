"""The coordinator: connect, take off, fly the mission, watch, and end safely."""
