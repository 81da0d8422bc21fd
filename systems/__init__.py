"""The LeafSystems of cotransport, one per module."""
