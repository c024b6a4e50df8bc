"""Estimators and fusion, registered under ``continuum_hil.estimators`` / ``.fusers``."""
