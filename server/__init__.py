"""racebound server package."""
