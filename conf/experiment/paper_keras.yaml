# @package _global_
# Table I as Keras would run it (the paper's stack): experiment=paper plus the three defaults in which
# Keras and PyTorch differ. Padded steps are masked in both (Keras: Masking/sample weights; here: -1
# labels), and both shuffle each epoch. What is left different: Keras's Adam adds eps to sqrt(v) before
# the bias correction, PyTorch after it (at eps 1e-7 the gap is negligible), and the paper's unstated
# targets for the x/y heads off Place steps (here: not scored).
defaults:
  - paper

model:
  net:
    # glorot-uniform input kernels, orthogonal recurrent kernels, zero biases, forget-gate bias 1.
    init: keras
  # Keras sums the three heads' cross-entropies with weight 1 each; arg_loss is the mean of x and y.
  arg_loss_weight: 2.0
  optimizer:
    eps: 1.0e-7  # Keras's Adam epsilon (PyTorch: 1e-8); lr 1e-3 and betas (0.9, 0.999) agree
logger:
  run_name: paper-keras-seed${seed}
