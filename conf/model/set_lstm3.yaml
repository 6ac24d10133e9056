# The paper's recurrent core (3 LSTM layers x 50 units) behind a set encoder over the cubes' tokens, with a pointer
# head that picks a cube: a planner for any number of cubes (src/models/networks.py, SetRecurrentNet). Pairs with
# encoding=set.
defaults:
  - lstm3

net:
  _target_: src.models.networks.SetRecurrentNet
  # Self-attention over the cube tokens and a global token (TEMP cells, report): width, heads, layers.
  d_model: 64
  heads: 4
  encoder_layers: 2
  # End needs every cube's own token to score as done (SetRecurrentNet.heads).
  end_gate: true
