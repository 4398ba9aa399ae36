"""racebound sim package."""
