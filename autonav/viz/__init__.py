"""autonav.viz."""
