# Each coordinate scaled to [0, 1]: 7 inputs.
_target_: src.data.encoding.build_encoder
name: continuous
grid_size: ${data.grid_size}
# Append the executor's report of the last action (ok, pick_slip, misplace) one-hot: 3 more inputs.
failure_signal: false
# Append the episode's start cells of A and B (their goals, swapped), encoded as the cells are: the planner
# reads them from the first observation, so the network need not remember them (docs/performance.md).
start_cells: false
