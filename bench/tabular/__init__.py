"""Exact dynamic-programming backend for finite MDPs (the grid-rooms tasks)."""
