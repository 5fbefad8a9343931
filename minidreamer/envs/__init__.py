"""Environments: the tiny games, Atari, VizDoom and any gymnasium env behind one ``make_env``,
and the ``Blackout`` wrapper. Importing this package registers the ``minidreamer/*`` ids.

Introduced in: notebooks/00_start_here.ipynb
"""

from minidreamer.envs.blackout import (Blackout, FixedBlackout, GrowingBlackout, RandomBlackout,
                                       blackout_spec, parse_blackout)
from minidreamer.envs.games import CatchEnv, DodgeEnv, RoadEnv
from minidreamer.envs.make import GAMES, make_atari, make_env, random_returns

__all__ = ["make_env", "random_returns", "make_atari", "GAMES", "CatchEnv", "DodgeEnv",
           "RoadEnv", "Blackout", "FixedBlackout", "RandomBlackout", "GrowingBlackout",
           "parse_blackout", "blackout_spec"]
