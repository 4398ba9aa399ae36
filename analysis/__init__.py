"""racebound analysis package."""
