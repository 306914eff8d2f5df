"""Shared test set-up: MAVLink 2 everywhere (must be set before pymavlink is first imported)."""

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
