# MLflow tracking. Point tracking_uri at a server (http://host:5000) to log there instead.
_target_: src.tracking.logger.EpochMLFlowLogger
tracking_uri: sqlite:///${paths.mlruns_dir}/mlflow.db
experiment_name: swap-cubes
artifact_location: ${paths.mlruns_dir}/artifacts
run_name: null
log_model: false
# train.py only: register the planner model under this name (null: log it, do not register it).
register_model: null
# train.py only: MLflow's CPU / memory / disk sampling, every 5 s (shows contention in shared sweeps).
system_metrics: true
