# Several CPU processes (gloo), as ddp.yaml does on GPUs: python train.py trainer=ddp_cpu trainer.devices=2
defaults:
  - default

strategy: ddp_spawn
accelerator: cpu
devices: 2
