"""The project's Hydra sweeper plugin: ``hydra/sweeper=optuna_study`` (optuna_study_sweeper.py)."""
