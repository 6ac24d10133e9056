# Each coordinate scaled to [0, 1]: 7 inputs.
_target_: src.data.encoding.build_encoder
name: continuous
grid_size: ${data.grid_size}
# Append the executor's report of the last action (ok, pick_slip, misplace) one-hot: 3 more inputs.
failure_signal: false
