"""Generation 1, World Models (Ha & Schmidhuber 2018), notebook 01: V (``vae``), M (``mdnrnn``),
C evolved with CMA-ES (``controller``) inside M's dream (``dream``); ``pipeline`` runs the three
stages on VizDoom Take Cover, ``iterative`` the paper's iterative procedure, ``files`` trains
and ships V and M, ``widgets`` lets you play with them.

Introduced in: notebooks/01_world_models.ipynb
"""
