"""Blade actuator: drives the relay from decisions and fails safe (ARCHITECTURE §6)."""
