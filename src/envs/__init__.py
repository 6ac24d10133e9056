"""Environments behind one contract (`src.envs.base.Env`): the symbolic grid and the robosuite arm."""
