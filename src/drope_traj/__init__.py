"""drope-traj: DRoPE-Traj sim-agents experiment framework (Lightning + Hydra).

Data flows one way through the sub-packages:
``womd`` / ``sumo`` -> ``data`` -> ``nn`` -> ``model`` -> ``metrics``
(+ ``womd`` submission export).
"""

__version__ = "0.1.0"
