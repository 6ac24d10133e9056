# A permute task's observation as one token per cube (its cell and goal one-hot, a held bit, a present bit), then
# the TEMP cells one-hot and the report (src/data/encoding.py), for model=set_lstm3: any number of cubes.
_target_: src.data.encoding.build_encoder
name: set
grid_size: ${data.grid_size}
# The executor's report of the last action (ok, pick_slip, misplace), one-hot.
failure_signal: true
start_cells: false
# Per cube, whether it rests on its goal and whether another cube does (what the expert reads), before its held bit.
goal_bits: false
