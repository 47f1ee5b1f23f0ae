"""autonav.control."""
