# The paper network (lstm3) with GRU cells instead of LSTM.
defaults:
  - lstm3
  - _self_

net:
  cell: gru
