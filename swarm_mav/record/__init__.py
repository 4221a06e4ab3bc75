"""Flight records in MCAP, the file formats: writing, reading, the schema, the control-start event
and importers of autopilot logs."""
