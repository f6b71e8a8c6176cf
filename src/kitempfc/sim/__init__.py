"""Closed-loop simulation: the loop and its seams (plant, sensor, estimator, actuator), scenarios."""
