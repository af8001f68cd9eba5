"""Synthetic data: parameter tables, populations, maps, measurement noise and signals."""
