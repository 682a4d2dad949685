"""Simulated plants and the simulated MAVLink vehicle that wraps them."""
