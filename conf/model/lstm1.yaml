# The paper network (lstm3) with 1 LSTM layer.
defaults:
  - lstm3
  - _self_

net:
  num_layers: 1
