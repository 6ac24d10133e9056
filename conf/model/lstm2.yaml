# 50 units x 2 lstm layer(s), three softmax heads (action, place x, place y), Adam.
_target_: src.models.module.PlannerModule
net:
  _target_: src.models.networks.RecurrentPlanner
  cell: lstm
  hidden_size: 50
  num_layers: 2
  dropout: 0.0
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
  # One fused kernel for all parameters: ~3x faster steps than the default for-each at batch 4 on CPU.
  fused: true
scheduler: null
arg_loss_weight: 1.0
