# Each coordinate scaled to [0, 1]: 7 inputs.
_target_: src.data.encoding.build_encoder
name: continuous
grid_size: ${data.grid_size}
