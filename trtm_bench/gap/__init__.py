"""Measured vs simulated: residuals, named causes, model extension, fit and gain (the sim-to-real gap)."""
