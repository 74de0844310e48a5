"""Capture: turning sensors into sequences of poses and frames."""
