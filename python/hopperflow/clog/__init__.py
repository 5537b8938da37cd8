"""Clogging: jams, restarts and avalanche statistics (``hopperflow clog``)."""
