"""autonav.sim."""
