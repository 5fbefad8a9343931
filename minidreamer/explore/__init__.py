"""Exploring without a reward: Plan2Explore's disagreement, CASCADE's population of explorers,
deployments, and tasks solved zero-shot inside the model. Importing it registers
``FourRooms-v0`` (``minidreamer.explore.rooms``).

Introduced in: notebooks/07_explore.ipynb
"""

from minidreamer.explore import rooms  # noqa: F401  (registers FourRooms-v0)
