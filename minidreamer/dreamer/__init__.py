"""Generation 2, DreamerV3 (Hafner et al. 2023), notebooks 02-03: the RSSM (``rssm``), the world
model and its losses (``world_model``), the actor-critic learned in imagination
(``actor_critic``), the agent that acts with both (``agent``), a latent planner (``planner``),
and a dream drawn beside reality (``imagine``).

Introduced in: notebooks/02_rssm.ipynb
"""
