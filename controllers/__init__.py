"""Pluggable controllers, registered under the ``continuum_hil.controllers`` entry points."""
