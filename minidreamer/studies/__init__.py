"""The notebooks' larger experiments: memory and blackouts (``memory``, notebook 04), the Pacman
study (``pacman``, notebook 05), and the default agent on a suite of envs (``suite``).

Introduced in: notebooks/04_transformer.ipynb
"""
