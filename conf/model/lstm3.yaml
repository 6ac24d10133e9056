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
  # torch.optim.Adam with less Python per step, bit for bit the same updates (src/models/optim.py).
  _target_: src.models.optim.LeanAdam
  _partial_: true
  lr: 0.001
  eps: 1.0e-8  # PyTorch's default (Keras's is 1e-7: experiment=paper_keras)
  fused: true  # one kernel for all parameters: faster steps at batch 4 on CPU (docs/benchmarks.md)
# The weight of arg_loss (the mean of the x and y losses); 2.0 is Keras's equal-weight sum of three losses.
arg_loss_weight: 1.0
# true: the heads, losses and counts as one autograd op with a hand-written backward (src/models/fused.py),
# faster at small batches; false: the reference, RecurrentNet's heads then the separate torch ops of
# src/models/metrics.py. Same losses, counts and gradients to float rounding (tests/test_fused_loss.py).
fused_loss: true
# Place heads: classification (softmax over the grid's cells, the paper's discrete domain) or
# regression (x, y in [0, 1], squared error on Place steps, decoded to the nearest cell: the paper's
# continuous domain, Fig. 3). Pair regression with encoding=continuous for the paper's continuous model.
arg_head: classification
