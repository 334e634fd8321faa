"""Measuring the speed/accuracy trade: reference images, metrics (MSE, relMSE, FLIP),
parameter sweeps and their plots."""
