# One process on the CPU (what default.yaml does): python train.py trainer=cpu
defaults:
  - default

accelerator: cpu
devices: 1
