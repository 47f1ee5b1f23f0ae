"""autonav.perception."""
