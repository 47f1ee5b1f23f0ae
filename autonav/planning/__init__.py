"""autonav.planning."""
