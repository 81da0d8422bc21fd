"""Shipped scenario files (YAML); see cotransport.diagrams.scenario for the format."""
