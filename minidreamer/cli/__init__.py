"""The command line, ``python -m minidreamer``: ``main`` parses and dispatches; each command's
code lives beside it.

Introduced in: notebooks/03_dreamer.ipynb
"""
