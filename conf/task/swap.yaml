# The paper's task: two cubes swap their cells, through one TEMP cell (src/task/spec.py).
name: swap
n_cubes: 2
goals: swap
n_temps: 1
