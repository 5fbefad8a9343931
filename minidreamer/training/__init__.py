"""Training loops: the replay buffer (``replay``), random collection (``collect``), fitting a world
model alone (``fit``), and the agent's loop of collect, update, evaluate and resume (``loop``).

Introduced in: notebooks/00_start_here.ipynb
"""
