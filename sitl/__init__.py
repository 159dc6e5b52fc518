"""Headless software-in-the-loop vehicles: PX4 SITL instances or the built-in stand-in."""
