"""Density service: patrol → mow decisions on the lawn's memory bank (ARCHITECTURE §4)."""
