# A permute task's observation in the paper's one-hot layout widened to the task's most cubes: per cube slot its
# cell and goal one-hot and a present bit, the held cube one-hot, the TEMP cells one-hot (src/data/encoding.py).
# Its size fixes the cube count a checkpoint can run.
_target_: src.data.encoding.build_encoder
name: slots
grid_size: ${data.grid_size}
# Append the executor's report of the last action (ok, pick_slip, misplace) one-hot: 3 more inputs.
failure_signal: true
start_cells: false
