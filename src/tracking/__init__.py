"""MLflow: the store, the experiment, run tags, the epoch-stepped logger, the sweep-parent callback."""
