# The paper's network: 3 LSTM layers x 50 units, three softmax heads (action, place x, place y), Adam.
# The other model options extend this one and change only their own keys.
_target_: src.models.lit_module.TeacherForcingModule
net:
  _target_: src.models.networks.RecurrentNet
  cell: lstm
  hidden_size: 50
  num_layers: 3
  dropout: 0.0
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
  fused: true  # one kernel for all parameters: faster steps at batch 4 on CPU (docs/benchmarks.md)
arg_loss_weight: 1.0
