# One-hot, grid_size inputs per coordinate (the paper's choice): 6 * grid_size + 1 inputs.
_target_: src.data.encoding.build_encoder
name: discrete
grid_size: ${data.grid_size}
# Append the executor's report of the last action (ok, pick_slip, misplace) one-hot: 3 more inputs.
failure_signal: false
