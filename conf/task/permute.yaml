# N cubes, any permutation of their cells (src/task/spec.py): each cube's goal is another cube's start cell.
name: permute
# 2 to 6 cubes, or a list the episodes draw from uniformly, e.g. [2,3,4].
n_cubes: 4
# derangement (every cube moves), any (fixed points allowed), or a list of cycle types, e.g. [[2],[3]] (one
# transposition or one 3-cycle; the other cubes stay home) or [[2,2]].
goals: derangement
# Free cells that may serve as TEMP (at least 1).
n_temps: 1
