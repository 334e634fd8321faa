"""The ambient light cache: its settings, the device's scan and count sort (``sort``), the hash
grid's layout (``grid``) and the photon pass with its estimator (``photon_cache``)."""
