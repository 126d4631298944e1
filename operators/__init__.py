"""Thin operators: gather settings, call one function of addon/, report."""
