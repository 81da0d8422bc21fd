"""cotransport: trust-driven role adaptation for human-robot co-transport, on Drake.

Subpackages:
    cotransport.systems    one LeafSystem per module (object, UR5e, human, sensor, MPC, arbiter)
    cotransport.diagrams   scenarios, the diagram builder, Meshcat drawing, running a scenario
    cotransport.studies    randomized scenarios and studies
"""

__version__ = "0.1.0"
