"""Flight records in MCAP: writing, reading, replay, import and report."""
