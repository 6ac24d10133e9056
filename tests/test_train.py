"""train.py end to end: Hydra compose, a real short run into MLflow, every experiment config."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from src.training.run import run_training
from tests.helpers import REPO, compose_train, needs_affinity, one_core, one_line_error

EPOCH_METRICS = [
    f"{split}/{name}"
    for split in ("train", "val")
    for name in ("loss", "action_loss", "arg_loss", "action_acc", "arg_acc", "place_acc", "seq_acc")
]
TEST_METRICS = [f"{split}/{name}" for split in ("test", "long") for name in ("action_acc", "arg_acc", "seq_acc")]


def test_fast_dev_run_through_compose(tmp_path):
    cfg = compose_train(["debug=fdr"], tmp_path)
    metrics = run_training(cfg)
    assert 0.0 <= metrics["val/action_acc"] <= 1.0
    assert not (tmp_path / "mlruns").exists(), "debug=fdr logs nothing"


@pytest.mark.slow
def test_short_run_logs_metrics_config_and_checkpoint(tmp_path, tiny_overrides):
    cfg = compose_train([*tiny_overrides, "logger.experiment_name=t"], tmp_path)
    metrics = run_training(cfg)
    client = MlflowClient(cfg.logger.tracking_uri)
    exp = client.get_experiment_by_name("t")
    assert exp.artifact_location.startswith(Path(cfg.paths.mlruns_dir).as_uri())
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.run_id == metrics["run_id"] and run.info.status == "FINISHED"
    for key in EPOCH_METRICS:
        history = client.get_metric_history(run.info.run_id, key)
        assert [m.step for m in history] == [0, 1], key  # one point per epoch, stepped by epoch
    assert set(TEST_METRICS) <= set(run.data.metrics)
    params = run.data.params
    assert params["data/n_train"] == "24" and params["model/net/hidden_size"] == "50"
    assert params["encoding/name"] == "discrete" and params["seed"] == "0"
    tags = run.data.tags
    assert tags["version.torch"].startswith("2.") and "version.mujoco" in tags and "version.robosuite" in tags
    assert len(tags["mlflow.source.git.commit"]) == 40 or tags["mlflow.source.git.commit"] == "unknown"
    names = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "checkpoints"} <= names
    ckpt_dir = Path(client.download_artifacts(run.info.run_id, "checkpoints", str(tmp_path / "dl")))
    ckpt = torch.load(ckpt_dir / "best.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["policy_spec"]["encoder"] == {"name": "discrete", "grid_size": 10}
    assert ckpt["policy_spec"]["net"]["num_layers"] == 3

    # A second run in the same output directory: Lightning writes best-v1.ckpt beside the first run's best.ckpt;
    # the second run gets its own, as checkpoints/best.ckpt, and nothing of the first.
    again = run_training(compose_train([*tiny_overrides, "logger.experiment_name=t", "seed=1"], tmp_path))
    assert again["run_id"] != metrics["run_id"]
    arts = [a.path for a in client.list_artifacts(again["run_id"], "checkpoints")]
    assert arts == ["checkpoints/best.ckpt"], arts
    got = Path(client.download_artifacts(again["run_id"], "checkpoints/best.ckpt", str(tmp_path / "dl2")))
    own = torch.load(tmp_path / "out" / "checkpoints" / "best-v1.ckpt", map_location="cpu", weights_only=False)
    theirs = torch.load(got, map_location="cpu", weights_only=False)
    assert theirs["policy_spec"]["mlflow_run_id"] == again["run_id"]
    assert all(torch.equal(theirs["state_dict"][k], v) for k, v in own["state_dict"].items())
    assert not all(torch.equal(ckpt["state_dict"][k], v) for k, v in own["state_dict"].items())


@pytest.mark.slow
def test_seed_fixes_metrics(tmp_path, tiny_overrides):
    runs = [run_training(compose_train([*tiny_overrides, "~logger"], tmp_path / str(i))) for i in range(2)]
    keys = [k for k in runs[0] if k.startswith(("val/", "test/", "long/"))]
    assert keys and all(runs[0][k] == runs[1][k] for k in keys)
    other = run_training(compose_train([*tiny_overrides, "~logger", "seed=1"], tmp_path / "s1"))
    assert any(other[k] != runs[0][k] for k in keys)


@pytest.mark.slow
def test_batched_generator_trains_like_the_reference_and_caches_under_its_own_key(tmp_path):
    """data.generator=batched: the same short recipe learns as well as on the reference data (its
    episodes differ, its distribution does not), and its splits never collide with the reference
    generator's cache entries."""
    from src.data.datamodule import ExpertDataModule
    from src.data.encoding import DiscreteEncoder

    acc = {}
    for gen in ("reference", "batched"):
        overrides = [
            "debug=tiny",
            "data.n_train=600",
            "data.n_val=200",
            "data.batch_size=16",
            "trainer.max_epochs=6",
            "model.optimizer.lr=0.01",
            "~logger",
            "test=false",
            f"data.generator={gen}",
        ]
        acc[gen] = run_training(compose_train(overrides, tmp_path / gen))["val/action_acc"]
    assert acc["batched"] > 0.75 and abs(acc["batched"] - acc["reference"]) < 0.06, acc
    kw = dict(n_train=8, n_val=4, n_test=4, n_long=2, cache_dir=str(tmp_path / "c"))
    ref, bat = (
        ExpertDataModule(DiscreteEncoder(10), **kw),
        ExpertDataModule(DiscreteEncoder(10), generator="batched", **kw),
    )
    ref.setup()
    bat.setup()
    assert set(bat.cache_status.values()) == {"built"}
    assert not torch.equal(ref.splits["train"].obs, bat.splits["train"].obs)
    assert len(list((tmp_path / "c").glob("*.npz"))) == 8


EXPERIMENTS = sorted(p.stem for p in (REPO / "conf" / "experiment").glob("*.yaml"))


@pytest.mark.slow
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_config_runs(experiment, tmp_path):
    cfg = compose_train([f"experiment={experiment}", "debug=fdr"], tmp_path)
    assert run_training(cfg)["val/action_acc"] >= 0.0


BAD_INPUTS = [
    ("data.failure_p=1.5", "data.failure_p"),
    ("data.grid_size=1", "data.grid_size"),
    ("encoding=foo", "encoding"),
    ("data.maxlen=5", "data.maxlen"),
    ("data.n_train=-3", "data.n_train"),
    ("data.disturb_p=-0.1", "data.disturb_p"),
    ("data.batch_size=0", "data.batch_size"),
    ("model=nope", "model"),
    ("data.generator=fast", "data.generator"),
    ("threads=-3", "threads"),
    ("seed=99999999999", "seed"),
    ("model.arg_head=regresion", "model.arg_head"),
    ("model.net.arg_head=regression", "model.net.arg_head"),
    ("model.net.init=tf", "model.net.init"),
    ("encoding.failure_signal=maybe", "encoding.failure_signal"),
    ("trainer.gradient_clip_val=-1", "trainer.gradient_clip_val"),
    ("logger.experiment_name=", "logger.experiment_name"),
    ("data.misplace_radius=0", "data.misplace_radius"),
    ("data.misplace_onto_special=sometimes", "data.misplace_onto_special"),
    ("data.carry_drop_p=1.0", "data.carry_drop_p"),
    ("encoding.start_cells=maybe", "encoding.start_cells"),
    ("encoding.failure_signal=1", "encoding.failure_signal"),  # 1 == True, but not a boolean
    ("+encoding.goal_bits=true", "encoding.goal_bits"),  # the set encoder's; the swap's has no cube tokens
    ("trainer.accumulate_grad_batches=0", "trainer.accumulate_grad_batches"),
    ("hydra.run.dir=/proc/self/run", "hydra.run.dir"),
]


# The real command line for a few of them (one line on stderr, exit 2, nothing written); the rest in-process.
CLI_BAD_INPUTS = [BAD_INPUTS[0], BAD_INPUTS[2], BAD_INPUTS[-1]]


@pytest.mark.parametrize("override,key", CLI_BAD_INPUTS)
def test_bad_input_fails_fast_with_one_line(override, key, tmp_path):
    mlruns = tmp_path / "mlruns"
    proc = subprocess.run(
        [sys.executable, "train.py", override, f"paths.mlruns_dir={mlruns}", f"paths.cache_dir={tmp_path}/c",
         f"hydra.run.dir={tmp_path}/out"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    line = one_line_error(proc)
    assert key in line and ("allowed" in line or "must be" in line)
    assert not mlruns.exists(), "no MLflow store or run is created"
    assert not (tmp_path / "c").exists(), "no data is generated"


@pytest.mark.parametrize("override,key", BAD_INPUTS)
def test_every_bad_input_is_refused_before_anything_exists(override, key, tmp_path, monkeypatch):
    """What train.py runs for each, in-process: the group check, then composition and `run_training`'s checks."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    import src.training.run
    from src.config.checks import check_group_overrides
    from src.config.errors import ConfigError

    def must_not_run(*_):
        raise AssertionError(f"{override} passed the checks and would train")

    monkeypatch.setattr(src.training.run, "_run", must_not_run)
    paths = [
        f"paths.mlruns_dir={tmp_path}/mlruns",
        f"paths.cache_dir={tmp_path}/cache",
        f"paths.output_dir={tmp_path}/o",
    ]
    with pytest.raises(ConfigError) as info:
        check_group_overrides([override], REPO / "conf")
        GlobalHydra.instance().clear()
        with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
            cfg = compose(config_name="train", overrides=[override, *paths])
        run_training(cfg)
    message = str(info.value)
    assert key in message and ("allowed" in message or "must be" in message) and "\n" not in message, message
    assert not (tmp_path / "mlruns").exists() and not (tmp_path / "cache").exists()


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
@pytest.mark.parametrize("batched", [True, False])
def test_rollout_callback_logs_success_and_drives_checkpoint_selection(tmp_path, tiny_overrides, batched):
    cfg = compose_train(
        [
            *tiny_overrides,
            "callbacks=rollout",
            "callbacks.grid_rollout.episodes=5",
            f"callbacks.grid_rollout.batched={batched}",
            "callbacks.progress_bar=null",
            "logger.experiment_name=ro",
        ],
        tmp_path,
    )
    metrics = run_training(cfg)
    client = MlflowClient(cfg.logger.tracking_uri)
    history = client.get_metric_history(metrics["run_id"], "rollout/success_rate")
    assert [m.step for m in history] == [0, 1] and all(0.0 <= m.value <= 1.0 for m in history)
    assert len(client.get_metric_history(metrics["run_id"], "rollout/mean_steps")) == 2
    ckpt = torch.load(Path(cfg.paths.output_dir) / "checkpoints" / "best.ckpt", map_location="cpu", weights_only=True)
    (state,) = [v for k, v in ckpt["callbacks"].items() if "monitor': 'rollout/success_rate'" in k]
    assert float(state["best_model_score"]) == max(m.value for m in history)


# Measured (docs/scale-out.md): after 3 epochs of this config, the two-process run's val/loss was 3.6e-4 from one
# process's and its accuracies equal; the tolerance leaves room for other processors' rounding.
DDP_TOLERANCE = {"val/loss": 2e-3, "val/action_acc": 0.02, "val/arg_acc": 0.02}


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_two_cpu_processes_make_one_run_with_the_metrics_of_one_process(tmp_path):
    """trainer=ddp_cpu trainer.devices=2 (gloo): one MLflow run, FINISHED, each epoch logged once, the closed-loop
    rollout played by one process and logged every epoch, and val metrics within a measured tolerance of one
    process's on the same data and global batch (each process takes its half of every batch)."""
    data = ["debug=tiny", "data.n_train=32", "data.n_val=16", "data.batch_size=8", "trainer.max_epochs=3", "test=false"]
    data += ["callbacks=rollout", "callbacks.grid_rollout.episodes=20"]
    proc = subprocess.run(
        [sys.executable, "train.py", *data, "trainer=ddp_cpu", "trainer.devices=2", "threads=1",
         f"paths.mlruns_dir={tmp_path}/mlruns", f"paths.cache_dir={tmp_path}/cache", f"hydra.run.dir={tmp_path}/ddp",
         "logger.experiment_name=ddp"],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "sync_dist" not in proc.stderr, "an epoch metric was logged unsynced"
    run_training(compose_train([*data, "logger.experiment_name=one"], tmp_path))  # one process, in this one

    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    histories = {}
    for name in ("ddp", "one"):
        (run,) = client.search_runs([client.get_experiment_by_name(name).experiment_id])
        assert run.info.status == "FINISHED"
        histories[name] = {
            key: [m.value for m in sorted(client.get_metric_history(run.info.run_id, key), key=lambda m: m.step)]
            for key in [*DDP_TOLERANCE, "rollout/success_rate"]
        }
        steps = [m.step for m in client.get_metric_history(run.info.run_id, "val/loss")]
        assert steps == [0, 1, 2], f"{name}: each epoch once"
    assert len(histories["ddp"]["rollout/success_rate"]) == 3
    (run,) = client.search_runs([client.get_experiment_by_name("ddp").experiment_id])
    assert run.data.metrics["time/fit_seconds"] > 0, "the spawned workers' fit time reaches the run"
    for key, tol in DDP_TOLERANCE.items():
        far = [(a, b) for a, b in zip(histories["ddp"][key], histories["one"][key], strict=True) if abs(a - b) > tol]
        assert not far, f"{key}: two processes vs one {far}"


@pytest.mark.skipif(torch.cuda.is_available(), reason="the refusal is for machines where torch sees no GPU")
@pytest.mark.parametrize("preset", ["gpu", "ddp"])
def test_a_gpu_preset_without_a_gpu_is_refused_in_one_line(preset, tmp_path):
    from src.config.errors import ConfigError
    from src.training.checks import check_train_config

    with pytest.raises(ConfigError, match="trainer.accelerator=gpu is not allowed here: torch sees no CUDA") as info:
        check_train_config(compose_train([f"trainer={preset}"], tmp_path))
    assert "\n" not in str(info.value)


def test_http_retries_are_bounded_unless_the_user_set_them(monkeypatch):
    """Against a tracking server, train.py bounds MLflow's HTTP retries (src.tracking.store.HTTP_SETTINGS: a dead
    server ends the run within about a minute, not MLflow's many minutes); a value the user set is kept; against
    a local store nothing is set. The end to end case, with a server killed mid-training, is in tests/test_mlflow.py."""
    from mlflow.environment_variables import MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR, MLFLOW_HTTP_REQUEST_MAX_RETRIES

    from src.tracking.store import HTTP_SETTINGS, bound_http_retries

    for key in HTTP_SETTINGS:  # unset, and put back as they were afterwards (bound_http_retries sets os.environ)
        monkeypatch.setenv(key, "")
        monkeypatch.delenv(key)
    bound_http_retries("sqlite:///x/mlflow.db")
    assert not set(HTTP_SETTINGS) & set(os.environ)
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "1")
    bound_http_retries("http://127.0.0.1:5000")
    assert MLFLOW_HTTP_REQUEST_MAX_RETRIES.get() == 1, "the user's value"
    assert MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR.get() == float(HTTP_SETTINGS["MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR"])
    assert {k: os.environ[k] for k in HTTP_SETTINGS} == {**HTTP_SETTINGS, "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1"}
    # bounded: a request to a dead server gives up after 1 + MAX_RETRIES tries of at most TIMEOUT seconds each, with
    # backoffs of FACTOR * 2**n seconds between them
    monkeypatch.delenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES")
    bound_http_retries("https://tracking.example")
    retries = int(os.environ["MLFLOW_HTTP_REQUEST_MAX_RETRIES"])
    factor, timeout = (
        float(os.environ["MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR"]),
        int(os.environ["MLFLOW_HTTP_REQUEST_TIMEOUT"]),
    )
    assert (1 + retries) * timeout + sum(factor * 2**n for n in range(retries)) <= 90


@needs_affinity
def test_threads_null_is_the_cores_this_process_may_use_not_the_machines():
    """``threads: null`` means every core the process may run on: its CPU affinity (a SLURM job's allocation,
    taskset), not ``os.cpu_count()``, which counts the node's every core. The calling thread's affinity is narrowed to
    one core for the check, then put back."""
    from src.config.cores import usable_cores
    from src.training.run import set_threads

    threads = torch.get_num_threads()
    with one_core() as mask:
        assert usable_cores() == 1
        assert set_threads(None) == 1 and torch.get_num_threads() == 1
    try:
        assert usable_cores() == len(mask)
        assert set_threads(2) == 2  # a number is a number (torch's pool threads would inherit a narrowed mask)
    finally:
        torch.set_num_threads(threads)


def test_a_run_goes_to_its_store_whatever_mlflow_variables_the_shell_sets(tmp_path, monkeypatch):
    """A user's shell may point MLflow elsewhere (a team server, a registry, an experiment, a run of its own): the
    run, its experiment and its registered model go where ``logger.*`` says, and nothing is sent to the shell's
    server (nothing listens on port 9)."""
    for key, value in {
        "MLFLOW_TRACKING_URI": "http://127.0.0.1:9",
        "MLFLOW_REGISTRY_URI": "http://127.0.0.1:9",
        "MLFLOW_EXPERIMENT_NAME": "someone-elses",
        "MLFLOW_RUN_ID": "0" * 32,
        # A request that did go to the shell's server fails at once rather than in MLflow's minutes of retries.
        "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0",
        "MLFLOW_HTTP_REQUEST_TIMEOUT": "2",
    }.items():
        monkeypatch.setenv(key, value)
    cfg = compose_train(["debug=tiny", "logger.system_metrics=false", "logger.register_model=shell-check"], tmp_path)
    metrics = run_training(cfg)
    client = MlflowClient(cfg.logger.tracking_uri, registry_uri=cfg.logger.tracking_uri)
    run = client.get_run(metrics["run_id"])
    assert run.info.status == "FINISHED" and run.info.run_id != "0" * 32
    assert client.get_experiment(run.info.experiment_id).name == cfg.logger.experiment_name
    assert [v.run_id for v in client.search_model_versions("name='shell-check'")] == [run.info.run_id]


def test_config_checks_name_the_key(tmp_path):
    """Training keys that used to crash after the run existed, now refused up front (in-process: fast)."""
    from src.config.errors import ConfigError
    from src.training.run import run_training

    cases = [
        ("seed=99999999999", "seed"),
        ("model.optimizer.lr=-1", "model.optimizer.lr"),
        ("data.grid_size=40000", "data.grid_size"),
        ("data.long_failure_p=0", "data.long_failure_p"),
        ("logger.tracking_uri=garbage://x", "logger.tracking_uri"),
    ]
    for override, key in cases:
        cfg = compose_train(["debug=tiny", override], tmp_path)
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            run_training(cfg)
    for key, value in (
        ("paths.cache_dir", "/proc/self/nocache"),
        ("logger.tracking_uri", "sqlite:////proc/self/x/m.db"),
        ("logger.artifact_location", "/proc/self/artifacts"),
    ):
        cfg = compose_train(["debug=tiny"], tmp_path)
        node, leaf = key.rsplit(".", 1)
        cfg[node.split(".")[0]][leaf] = value
        with pytest.raises(ConfigError, match="not writable"):
            run_training(cfg)
    assert not (tmp_path / "mlruns").exists() and not (tmp_path / "cache").exists()


def test_a_length_range_the_failure_rate_never_draws_is_one_line(tmp_path, tiny_overrides):
    """Episodes of 31..100 steps at failure_p 0.01: (almost) never drawn; the long split's keys are named, with the rate."""
    from src.config.errors import ConfigError

    cfg = compose_train([*tiny_overrides, "data.long_failure_p=0.01", "data.n_long=5"], tmp_path)
    with pytest.raises(ConfigError) as info:
        run_training(cfg)
    message = str(info.value)
    assert message.startswith("data.long_min_len..data.long_max_len=") and "pick 0.01, place 0.01" in message, message
    assert "\n" not in message and "raise data.long_failure_p" in message
    assert not (tmp_path / "mlruns").exists()


@pytest.mark.parametrize(
    "script,override,line",
    [
        (
            "train.py",
            "trainer.max_epoch=3",
            "the config has no key trainer.max_epoch; did you mean trainer.max_epochs?",
        ),
        ("train.py", "tracking.uri=x", "the config has no key tracking.uri; did you mean logger.tracking_uri?"),
        ("evaluate.py", "eval.episode=3", "the config has no key eval.episode; did you mean eval.episodes?"),
        ("train.py", "model.optimizer.lr=[1", "model.optimizer.lr=[1 is not allowed"),
    ],
)
def test_a_misspelt_key_is_one_line_naming_the_nearest(script, override, line, tmp_path):
    proc = subprocess.run([sys.executable, script, override, f"hydra.run.dir={tmp_path}/o"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert line in one_line_error(proc)


def test_a_trainer_key_lightning_does_not_take_is_refused_before_the_data(tmp_path, tiny_overrides):
    from src.config.errors import ConfigError

    cfg = compose_train([*tiny_overrides, "+trainer.max_epoch=3"], tmp_path)
    with pytest.raises(ConfigError, match=r"Trainer takes no argument max_epoch; did you mean trainer.max_epochs\?"):
        run_training(cfg)
    assert not (tmp_path / "cache").exists() and not (tmp_path / "mlruns").exists()
