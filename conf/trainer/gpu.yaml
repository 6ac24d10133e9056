# One GPU: python train.py trainer=gpu [trainer.precision=16-mixed|bf16-mixed]
defaults:
  - default

accelerator: gpu
devices: 1
precision: 32-true
# cuDNN's LSTM and cuBLAS have ops without a deterministic kernel: warn on them rather than fail.
deterministic: warn
