# The paper's network: 3 LSTM layers x 50 units, three softmax heads (action, place x, place y), Adam.
# The other model options extend this one and change only their own keys.
_target_: src.models.lit_module.TeacherForcingModule
net:
  _target_: src.models.networks.RecurrentNet
  cell: lstm
  hidden_size: 50
  num_layers: 3
  dropout: 0.0
  arg_head: ${..arg_head}
  # torch: PyTorch's default initialisers; keras: Keras's (experiment=paper_keras).
  init: torch
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
  eps: 1.0e-8  # PyTorch's default (Keras's is 1e-7: experiment=paper_keras)
  # One kernel for all parameters (public flag, CPU and CUDA); faster than foreach at batch 4 on CPU: docs/performance.md
  fused: true
# The weight of arg_loss (the mean of the x and y losses); 2.0 is Keras's equal-weight sum of three losses.
arg_loss_weight: 1.0
# Place heads: classification (softmax over the grid's cells, the paper's discrete domain) or
# regression (x, y in [0, 1], squared error on Place steps, decoded to the nearest cell). Paired with
# encoding=continuous: a reconstruction of the paper's continuous model (squared error; Table I says cross-entropy).
arg_head: classification
