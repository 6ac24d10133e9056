"""The project's Hydra launcher plugin: ``hydra/launcher=processes`` (processes_launcher.py)."""
