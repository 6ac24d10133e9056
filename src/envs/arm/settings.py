"""The arm env's observer and video settings (``env.observer``, ``env.perception``, ``env.video``), checked without loading robosuite or
torch: by `ArmEnv` and `build_detector` as they build, and by evaluate.py before anything loads, so that a
mistyped setting is one line in about a second rather than after the imports and the scene."""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence

from src.envs.base import EnvConfigError

# Where the planner's cube cells come from: the simulator's state, or the perception camera's frames.
OBSERVERS = ("state", "camera")
DETECTORS = ("color", "learned")
# Where the camera's pose comes from: the simulator's model (taken once), or the board's markers in every frame.
BOARDS = ("model", "markers")


def check_detector(name, checkpoint=None, min_confidence=0.9) -> None:
    """``env.perception.detector`` and the learned detector's ``checkpoint`` (set) and ``min_confidence``."""
    if name not in DETECTORS:
        raise EnvConfigError(f"env.perception.detector={name!r} is not allowed; one of: {', '.join(DETECTORS)}")
    if name != "learned":
        return
    if not checkpoint:
        raise EnvConfigError(
            "env.perception.checkpoint is not set; give the best.ckpt (or runs:/<id>) of a train_perception.py run"
        )
    if isinstance(min_confidence, bool) or not isinstance(min_confidence, int | float) or not 0 < min_confidence <= 1:
        raise EnvConfigError(
            f"env.perception.min_confidence={min_confidence!r} is not allowed; it must be a number in (0, 1]"
        )


def check_observer(observer, perception: Mapping | None) -> None:
    """``env.observer`` and, for the camera, every ``env.perception`` key the camera observer reads."""
    if observer not in OBSERVERS:
        raise EnvConfigError(f"env.observer={observer!r} is not allowed; one of: {', '.join(OBSERVERS)}")
    perception = perception or {}
    looks = perception.get("looks", 3)
    if isinstance(looks, bool) or not isinstance(looks, int) or looks < 1:
        raise EnvConfigError(f"env.perception.looks={looks!r} is not allowed; it must be a whole number >= 1")
    if observer != "camera":
        return
    for key in ("width", "height"):
        value = perception.get(key, 192)
        if isinstance(value, bool) or not isinstance(value, int) or not 32 <= value <= 4096:
            raise EnvConfigError(f"env.perception.{key}={value!r} is not allowed; give pixels from 32 to 4096")
    detector = perception.get("detector", "color")
    check_detector(detector, perception.get("checkpoint"), perception.get("min_confidence", 0.9))
    distractors = perception.get("distractors", 0)
    if isinstance(distractors, bool) or not isinstance(distractors, int) or not 0 <= distractors <= 12:
        raise EnvConfigError(f"env.perception.distractors={distractors!r} is not allowed; give 0 to 12 boxes")
    randomise = perception.get("randomise", False)
    if not isinstance(randomise, bool):
        raise EnvConfigError(
            f"env.perception.randomise={randomise!r} is not allowed; true or false (env/view=nominal, randomised, cluttered)"
        )
    robot_paint = perception.get("robot_paint", 0.0)
    if isinstance(robot_paint, bool) or not isinstance(robot_paint, int | float) or not 0 <= robot_paint <= 1:
        raise EnvConfigError(
            f"env.perception.robot_paint={robot_paint!r} is not allowed; give the share of the robot's parts painted, 0 to 1"
        )
    if robot_paint and not randomise:
        raise EnvConfigError(
            f"env.perception.robot_paint={robot_paint!r} needs env.perception.randomise=true: the randomiser paints "
            "the robot (env/view=cluttered)"
        )
    board = perception.get("board", "model")
    if board not in BOARDS:
        raise EnvConfigError(f"env.perception.board={board!r} is not allowed; one of: {', '.join(BOARDS)}")


def filmed_episodes(video: Mapping | None) -> Collection[int]:
    """The episode indices ``env.video.episodes`` films: a count N films the first N (0: none), a list those
    episodes (``[21]``: the 22nd alone, as `evaluate.py` seeds it)."""
    episodes = (video or {}).get("episodes", 0)
    whole = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0  # noqa: E731
    if whole(episodes):
        return range(episodes)
    if isinstance(episodes, Sequence) and not isinstance(episodes, str) and all(whole(i) for i in episodes):
        return frozenset(episodes)
    raise EnvConfigError(
        f"env.video.episodes={episodes!r} is not allowed; give how many episodes to film from the first (0: none), "
        "or a list of episode indices such as [21]"
    )
