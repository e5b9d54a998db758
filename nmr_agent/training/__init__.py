"""Behaviour cloning: dataset frames as samples, query sampling, losses, the loop, calibration."""
