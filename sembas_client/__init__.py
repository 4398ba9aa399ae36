"""racebound sembas_client package."""
