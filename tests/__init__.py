"""Test suite; a package so that tests/<area> folders do not shadow top-level modules (e.g.
sumo)."""
