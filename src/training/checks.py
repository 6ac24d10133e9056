"""Start-up checks of a training config: every user-facing key, before any data or MLflow run exists."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from src.config.checks import (
    check_choice,
    check_failure_shape,
    check_int,
    check_logger,
    check_prob,
    check_writable_dir,
    get_key,
)
from src.config.errors import ConfigError
from src.data.encoding import ENCODERS
from src.data.generator import GENERATORS
from src.models.networks import ARG_HEADS, CELLS, INITS
from src.task.spec import TaskError, as_spec
from src.task.world import min_episode_len

# The network classes, by the encodings they read (model.net._target_).
SET_NET = "src.models.networks.SetRecurrentNet"

# Cells are stored as int16 in the dataset cache, and one-hot inputs grow as 6 x grid_size: 256 is far
# beyond the paper's 10 and far inside both limits.
MAX_GRID_SIZE = 256
# The learned detector's frames: at most this many cubes, each its own colour (A to E).
MAX_FRAME_CUBES = 5
# How far the board encoder's training views may be varied: pixels moved, degrees turned, a colour channel's gain.
AUGMENTATION_MAX = {"shift_px": 4.0, "turn_deg": 10.0, "gain": 0.5}
MAX_SEED = 2**32 - 1  # numpy's and Lightning's seed range


def check_train_config(cfg: DictConfig) -> None:
    """Raise `ConfigError` for the first invalid key of a training config."""
    for key in (
        "data.failure_p",
        "data.pick_fail_p",
        "data.place_fail_p",
        "data.disturb_p",
        "data.long_failure_p",
        "data.long_disturb_p",
        "data.carry_drop_p",
        "data.disturb_goal_p",
    ):
        check_prob(cfg, key)
    check_failure_shape(cfg, "data")
    grid = check_int(cfg, "data.grid_size", 3)
    if grid > MAX_GRID_SIZE:
        raise ConfigError(
            f"data.grid_size={grid} is not allowed; data.grid_size must be an integer in [3, {MAX_GRID_SIZE}]"
        )
    task = check_task(cfg, grid)
    shortest = min_episode_len(task)
    maxlen = check_int(cfg, "data.maxlen", shortest, f" (the shortest episode has {shortest} steps)")
    for key in ("data.n_train", "data.n_val", "data.n_test", "data.n_long", "data.batch_size", "data.eval_batch_size"):
        check_int(cfg, key, 1)
    if OmegaConf.select(cfg, "trainer.accumulate_grad_batches") is not None:
        check_int(cfg, "trainer.accumulate_grad_batches", 1)
    clip = OmegaConf.select(cfg, "trainer.gradient_clip_val")
    if clip is not None and (isinstance(clip, bool) or not isinstance(clip, int | float) or clip < 0):
        raise ConfigError(
            f"trainer.gradient_clip_val={clip!r} is not allowed; trainer.gradient_clip_val must be "
            "a number >= 0 (0 or null: no clipping)"
        )
    lo = check_int(cfg, "data.long_min_len", maxlen + 1, " (data.maxlen + 1: long sequences never occur in training)")
    check_int(cfg, "data.long_max_len", lo, " (data.long_min_len)")
    if not get_key(cfg, "data.long_failure_p") and not get_key(cfg, "data.long_disturb_p"):
        raise ConfigError(
            f"data.long_failure_p={get_key(cfg, 'data.long_failure_p')!r} is not allowed with data.long_disturb_p=0: "
            f"without failures or disturbances every episode has {shortest} steps or fewer, so no long "
            f"({lo}+ steps) episode can be drawn; use a value in (0, 1)"
        )
    check_choice(cfg, "data.generator", GENERATORS)
    check_choice(cfg, "encoding.name", sorted(ENCODERS))
    check_choice(cfg, "encoding.failure_signal", [False, True])
    check_choice(cfg, "encoding.start_cells", [False, True])
    _check_encoding_for_task(cfg, task)
    check_choice(cfg, "model.net.cell", sorted(CELLS))
    check_choice(cfg, "model.arg_head", list(ARG_HEADS))
    if get_key(cfg, "model.net.arg_head") != get_key(cfg, "model.arg_head"):
        raise ConfigError(
            f"model.net.arg_head={get_key(cfg, 'model.net.arg_head')!r} is not allowed: it must equal "
            f"model.arg_head={get_key(cfg, 'model.arg_head')!r}; set model.arg_head only"
        )
    check_choice(cfg, "model.net.init", list(INITS))
    check_int(cfg, "model.net.hidden_size", 1)
    check_int(cfg, "model.net.num_layers", 1)
    if OmegaConf.select(cfg, "model.net._target_") == SET_NET:
        check_choice(cfg, "model.net.end_gate", [False, True])
    _check_run(cfg)
    scheduler = get_key(cfg, "scheduler") if "scheduler" in cfg else None
    if scheduler is not None and not isinstance(scheduler, DictConfig):
        raise ConfigError(f"scheduler={scheduler!r} is not allowed; choose scheduler=none or scheduler=cosine")
    if scheduler and "_target_" not in scheduler:  # e.g. experiment=robust scheduler=none: eta_min alone
        raise ConfigError(
            f"scheduler has keys {sorted(scheduler)} but no scheduler; with scheduler=none drop them "
            "(e.g. ~scheduler.eta_min), or choose scheduler=cosine"
        )


def check_task(cfg: DictConfig, grid_size: int):
    """The ``task`` node as a `TaskSpec` (none: the swap), or a `ConfigError` naming the setting."""
    node = cfg.get("task")
    if node is not None and not isinstance(node, DictConfig):
        raise ConfigError(f"task={node!r} is not allowed; choose task=swap or task=permute")
    try:
        task = as_spec(node)
        task.check(grid_size)
    except (TaskError, TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc
    return task


def _check_encoding_for_task(cfg: DictConfig, task) -> None:
    """The encoding reads the task's observations, and the network reads the encoding."""
    name = get_key(cfg, "encoding.name")
    readers = sorted(n for n, c in ENCODERS.items() if c.reads_swap == task.is_swap)
    if name not in readers:
        raise ConfigError(f"encoding={name} is not allowed with task={task.name}; choose one of {readers}")
    if not task.is_swap and get_key(cfg, "encoding.start_cells"):
        raise ConfigError(
            f"encoding.start_cells=true is not allowed with task={task.name}: its observations give each cube's goal"
        )
    goal_bits = OmegaConf.select(cfg, "encoding.goal_bits", default=False)
    if not isinstance(goal_bits, bool):
        raise ConfigError(f"encoding.goal_bits={goal_bits!r} is not allowed; choose true or false")
    if goal_bits and name != "set":
        raise ConfigError(f"encoding.goal_bits=true is not allowed with encoding={name}: it is encoding=set's")
    set_net = OmegaConf.select(cfg, "model.net._target_") == SET_NET
    if set_net != (name == "set"):
        raise ConfigError(
            f"encoding={name} with model={'set_lstm3' if set_net else 'a flat network'} is not allowed; the set "
            "network (model=set_lstm3) reads encoding=set, and encoding=set needs it"
        )


def _check_run(cfg: DictConfig) -> None:
    """The keys every training run has: epochs, accelerator, seed, threads, learning rate, cache, logger."""
    check_int(cfg, "trainer.max_epochs", 1)
    _check_accelerator(cfg)
    seed = check_int(cfg, "seed", 0)
    if seed > MAX_SEED:
        raise ConfigError(f"seed={seed} is not allowed; seed must be an integer in [0, {MAX_SEED}]")
    if get_key(cfg, "threads") is not None:
        check_int(cfg, "threads", 1, " (or null: every core this process may use)")
    lr = cfg.model.optimizer.get("lr")
    if isinstance(lr, bool) or not isinstance(lr, int | float) or not lr > 0:
        raise ConfigError(f"model.optimizer.lr={lr!r} is not allowed; model.optimizer.lr must be a number > 0")
    check_writable_dir("paths.cache_dir", get_key(cfg, "paths.cache_dir"))
    if cfg.get("logger") is not None:
        check_logger(cfg)


def check_perception_config(cfg: DictConfig) -> None:
    """Raise `ConfigError` for the first invalid key of a ``train_perception`` config (the learned encoder)."""
    from src.envs.arm import SUPPORTED_ROBOTS

    for key in ("data.n_train", "data.n_val", "data.n_test", "data.n_arm", "data.batch_size", "data.eval_batch_size"):
        check_int(cfg, key, 1)
    robots = get_key(cfg, "data.source.robots")
    if (
        isinstance(robots, str)
        or not OmegaConf.is_list(robots)
        or not robots
        or any(r not in SUPPORTED_ROBOTS for r in robots)
    ):
        raise ConfigError(
            f"data.source.robots={robots!r} is not allowed; give a list of robots from: {', '.join(SUPPORTED_ROBOTS)}"
        )
    for key in ("data.source.randomized_p", "data.source.arm_p"):
        check_prob(cfg, key)
    grid = check_int(cfg, "data.source.grid_size", 3)
    if grid > MAX_GRID_SIZE:
        raise ConfigError(f"data.source.grid_size={grid} is not allowed; it must be an integer in [3, {MAX_GRID_SIZE}]")
    render = check_int(cfg, "data.source.render_size", 32)
    if render > 4096:
        raise ConfigError(f"data.source.render_size={render} is not allowed; give pixels from 32 to 4096")
    cubes = check_int(cfg, "data.source.cubes", 2)
    if cubes > MAX_FRAME_CUBES:
        raise ConfigError(
            f"data.source.cubes={cubes} is not allowed; give 2 to {MAX_FRAME_CUBES} cubes (colours the colour "
            "detector also separates)"
        )
    distractors = check_int(cfg, "data.source.distractors", 0)
    if distractors > 12:
        raise ConfigError(f"data.source.distractors={distractors} is not allowed; give 0 to 12 boxes")
    cell_px = check_int(cfg, "data.source.cell_px", 1)
    if cell_px != 8:
        raise ConfigError(
            f"data.source.cell_px={cell_px} is not allowed; the encoder's three stride-2 convolutions take a cell of 8 "
            "pixels to one feature vector"
        )
    check_int(cfg, "data.source.margin", 0)
    check_int(cfg, "data.source.workers", 1)
    check_int(cfg, "model.net.channels", 1)
    augmentation = get_key(cfg, "model.augmentation")
    if augmentation is not None:
        if not OmegaConf.is_dict(augmentation) or set(augmentation) != {"shift_px", "turn_deg", "gain"}:
            raise ConfigError(
                f"model.augmentation={augmentation!r} is not allowed; give null or shift_px, turn_deg and gain"
            )
        for key, top in AUGMENTATION_MAX.items():
            value = augmentation[key]
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= top:
                raise ConfigError(f"model.augmentation.{key}={value!r} is not allowed; give a number from 0 to {top}")
    conf = get_key(cfg, "model.min_confidence")
    if isinstance(conf, bool) or not isinstance(conf, int | float) or not 0 < conf <= 1:
        raise ConfigError(f"model.min_confidence={conf!r} is not allowed; it must be a number in (0, 1]")
    _check_run(cfg)


def _check_accelerator(cfg: DictConfig) -> None:
    """A GPU preset on a machine without a visible CUDA device fails here, in one line, not in Lightning."""
    accelerator = OmegaConf.select(cfg, "trainer.accelerator")
    if accelerator in ("gpu", "cuda"):
        import torch  # only for a GPU preset: the other checks run before torch loads

        if not torch.cuda.is_available():
            raise ConfigError(
                f"trainer.accelerator={accelerator} is not allowed here: torch sees no CUDA device "
                f"(torch {torch.__version__}); use trainer=cpu or trainer=ddp_cpu, or a CUDA build on a GPU machine"
            )
