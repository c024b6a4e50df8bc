"""Device models and drivers for continuum-hil."""
