"""What every study feature stands on: audit, protocol plans, the participant context and
phase guard, slots, initial-state streams and step ingestion. Nothing here imports a
feature."""
