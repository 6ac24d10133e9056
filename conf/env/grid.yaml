# The symbolic grid world (src/envs/grid.py): the generator's own dynamics, in closed loop.
_target_: src.envs.grid.GridWorld
grid_size: null         # null: the checkpoint's grid size
