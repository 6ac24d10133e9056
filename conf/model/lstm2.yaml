# The paper network (lstm3) with 2 LSTM layers.
defaults:
  - lstm3
  - _self_

net:
  num_layers: 2
