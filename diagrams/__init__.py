"""Scenarios, the diagram builder, Meshcat drawing and single runs."""
