# Cosine annealing of the learning rate over the run's epochs, down to eta_min.
_target_: torch.optim.lr_scheduler.CosineAnnealingLR
_partial_: true
T_max: ${trainer.max_epochs}
eta_min: 1.0e-4
