# The paper network (lstm3) with 128 units per layer.
defaults:
  - lstm3
  - _self_

net:
  hidden_size: 128
