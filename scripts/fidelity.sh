#!/usr/bin/env bash
# The runs behind docs/fidelity.md: every number there comes from this script's MLflow runs.
#   bash scripts/fidelity.sh fast        # the fast-recipe table (minutes)
#   bash scripts/fidelity.sh paper       # the paper-recipe table (about 10 min per run on one core)
#   bash scripts/fidelity.sh seeds       # experiment=paper vs experiment=paper_keras, seeds 0-2
#   bash scripts/fidelity.sh signal      # encoding.failure_signal on and off
#   bash scripts/fidelity.sh regression_weight   # the regression heads with a 50x argument loss weight
#   bash scripts/fidelity.sh keras_ablation      # paper_keras's three changes one at a time
# Closed loop: evaluate.py on the grid, 10,000 episodes, batched, no baselines (their success is 1.0).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}

run_id() {  # the newest finished training run with this MLflow run name
  $PY - "$1" <<'PYEOF'
import sys
from mlflow.tracking import MlflowClient
from src import REPO_ROOT
client = MlflowClient(f"sqlite:///{REPO_ROOT}/mlruns/mlflow.db")
exp = client.get_experiment_by_name("swap-cubes")
runs = client.search_runs([exp.experiment_id], f"tags.`mlflow.runName` = '{sys.argv[1]}' and attributes.status = 'FINISHED'",
                          order_by=["attributes.start_time DESC"], max_results=1)
print(runs[0].info.run_id)
PYEOF
}

train_eval() {  # name, then train.py overrides; evaluates at failure_p 0.2 (and EVAL_EXTRA conditions)
  local name=$1; shift
  $PY train.py "$@" "logger.run_name=$name"
  local id; id=$(run_id "$name")
  for cond in ${EVALS:-"eval.failure_p=0.2"}; do
    $PY evaluate.py "checkpoint=runs:/$id" eval.episodes=10000 eval.batched=true 'eval.baselines=[]' ${cond//,/ }
  done
}

case "${1:-}" in
  fast)
    train_eval fast-discrete-classification experiment=fast
    train_eval fast-continuous-classification experiment=fast encoding=continuous
    train_eval fast-continuous-regression experiment=fast encoding=continuous model.arg_head=regression
    train_eval fast-discrete-regression experiment=fast model.arg_head=regression ;;
  regression_weight)  # how much of the regression head's gap is the squared error's small scale
    train_eval fast-continuous-regression-w50 experiment=fast encoding=continuous model.arg_head=regression \
      model.arg_loss_weight=50
    train_eval fast-discrete-regression-w50 experiment=fast model.arg_head=regression model.arg_loss_weight=50 ;;
  paper)
    train_eval paper-continuous-classification experiment=paper encoding=continuous
    train_eval paper-continuous-regression experiment=paper encoding=continuous model.arg_head=regression
    train_eval paper-discrete-regression experiment=paper model.arg_head=regression ;;
  seeds)
    $PY train.py -m experiment=paper seed=0,1,2 'logger.run_name=paper-seed${seed}' &
    $PY train.py -m experiment=paper_keras seed=0,1,2 'logger.run_name=paper-keras-seed${seed}'
    wait
    for n in paper-seed0 paper-seed1 paper-seed2 paper-keras-seed0 paper-keras-seed1 paper-keras-seed2; do
      $PY evaluate.py "checkpoint=runs:/$(run_id $n)" eval.episodes=10000 eval.batched=true 'eval.baselines=[]'
    done
    $PY figures.py --runs "$(run_id paper-seed0),$(run_id paper-seed1),$(run_id paper-seed2)" --prefix paper_3seeds
    $PY figures.py --runs "$(run_id paper-keras-seed0),$(run_id paper-keras-seed1),$(run_id paper-keras-seed2)" \
      --prefix paper_keras_3seeds ;;
  signal)
    # All 20 epochs (callbacks=default), and the checkpoint chosen on val/seq_acc (every step of a sequence
    # right): with the signal, action accuracy reaches 1.0 within a few epochs, before the place heads have
    # learned, so fast's early stop and a val/action_acc selection would both keep an early epoch.
    EVALS="eval.failure_p=0.2 eval.failure_p=0.5 eval.failure_p=0.2,eval.disturb_p=0.1"
    SEL="callbacks=default callbacks.model_checkpoint.monitor=val/seq_acc"
    train_eval fast-signal-off experiment=fast $SEL
    train_eval fast-signal-on experiment=fast $SEL encoding.failure_signal=true
    train_eval fast-disturb-signal-off experiment=fast $SEL data.disturb_p=0.1
    train_eval fast-disturb-signal-on experiment=fast $SEL data.disturb_p=0.1 encoding.failure_signal=true ;;
  keras_ablation)  # experiment=paper with one of paper_keras's three changes at a time, seed 0
    train_eval paper-keras-init-only experiment=paper model.net.init=keras
    train_eval paper-keras-loss-only experiment=paper model.arg_loss_weight=2.0
    train_eval paper-keras-eps-only experiment=paper model.optimizer.eps=1e-7 ;;
  *) echo "usage: bash scripts/fidelity.sh fast|paper|seeds|signal|regression_weight|keras_ablation" >&2; exit 2 ;;
esac
