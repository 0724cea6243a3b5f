"""The vectorised Go2 environment: physics core (``sim``) and the MDP around it."""

from newton_go2.env.sim import Go2Sim, SimCfg

__all__ = ["Go2Sim", "SimCfg"]
