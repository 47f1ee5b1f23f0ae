"""The built-in benchmark suites (TOML files, package data): smoke, standard, faults."""
