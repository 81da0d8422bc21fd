"""Randomized scenarios and studies."""
