"""Drivers: the hardware side of the loop, one module per backend, plus the plant they share."""
