_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
accelerator: cpu
devices: 1
min_epochs: 1
max_epochs: 150
num_sanity_val_steps: 0
check_val_every_n_epoch: 1
log_every_n_steps: 50
deterministic: true
# Multi-process presets (ddp, ddp_cpu): the datamodule shares each batch out itself, so that Lightning's sampler
# does not split the batch list (no effect with one process).
use_distributed_sampler: false
# Lightning's defaults, spelled out so that trainer.gradient_clip_val=1.0 or trainer.accumulate_grad_batches=2 set them.
gradient_clip_val: null
accumulate_grad_batches: 1
enable_model_summary: false
plugins:
  - _target_: src.training.checkpoint_io.AtomicCheckpointIO
