"""The rollout loops: `rollout_episode` for any `Env` and `Policy`, `rollout_batch` as the grid's fast path."""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

from src.envs.base import Env, StepInfo
from src.policies.base import BatchPolicy, Policy
from src.task import batch_world as bw
from src.task import world
from src.task.decision import Decision
from src.task.events import INJECTED_FAILURES, Event
from src.task.observation import report_codes
from src.task.spec import TaskSpec, cycle_type, layout_of, min_moves
from src.task.world import FailureModel

OUTCOMES = ("success", "premature_end", "timeout", "aborted")
# What came just before a policy first departed from the expert (`ExpertShadow`'s "after"): an event's label, the
# start of the episode, or a disturbance. `rollout_batch` stores the index into this tuple (-1: no departure).
CONTEXTS = (*(e.label for e in Event), "start", "disturbance")


class ExpertShadow:
    """Records where a policy first departs from what the expert would do in the env's true state.

    The true state includes the held cube and the start cells, so the first departure in a failed episode
    says at which step, and after which event, the planner went wrong.
    """

    def __init__(self, task: TaskSpec | None = None):
        self.task = task or TaskSpec()
        self.reset()

    def reset(self) -> None:
        self.first_deviation: dict | None = None
        self._step, self._last_event = 0, "start"

    def before_step(self, state: world.WorldState, decision: Decision) -> None:
        if self.first_deviation is None:
            action, place = world.expert_action(state, self.task)
            if decision.action_id != action or (action == world.PLACE and decision.place != place):
                self.first_deviation = {
                    "step": self._step,
                    "after": self._last_event,
                    "expert": str(Decision.of_action(action, place, swap=self.task.is_swap)),
                    "planner": str(decision),
                }

    def after_step(self, info: StepInfo) -> None:
        self._step += 1
        self._last_event = "disturbance" if info.disturbed else info.event.label


def rollout_episode(policy: Policy, env: Env, seed=None, max_steps: int = 100) -> dict:
    """Run ``policy`` in ``env`` until it says End, the env aborts, or ``max_steps`` decisions pass.

    Success means the policy said End with the swap complete within the budget. Returns: success, outcome
    (one of `OUTCOMES`), abort (why, or None), steps, injected (failures per kind), disturbances, invalid
    (impossible decisions), physical_failures, first_deviation, wall_s, latencies_ns, and, where the env
    reports them (the arm), primitive_wall_s per primitive kind and sim_s; with the arm's camera observer,
    perception (a record per observation: tries, whether it differed from the state, what could not be read),
    perception_errors and reobservations.
    """
    t_episode = time.perf_counter()
    obs = env.reset(seed=seed)
    policy.reset()
    task = getattr(env, "task", None) or TaskSpec()
    shadow = ExpertShadow(task)
    start = env.state
    events: Counter = Counter()
    disturbances, latencies = 0, []
    primitive_wall: dict[str, list[float]] = {}
    perception: list[dict] = []
    sim_s = 0.0
    outcome, abort, steps, places = "timeout", None, 0, 0
    for steps in range(1, max_steps + 1):
        t0 = time.perf_counter_ns()
        decision = policy.act(obs)
        places += decision.action_id == world.PLACE
        latencies.append(time.perf_counter_ns() - t0)
        shadow.before_step(env.state, decision)
        obs, info = env.step(decision)
        shadow.after_step(info)
        events[info.event] += 1
        disturbances += info.disturbed
        if "primitive" in info.extras:
            primitive_wall.setdefault(info.extras["primitive"], []).append(info.extras["wall_s"])
            sim_s += info.extras["sim_s"]
        perception.extend(info.extras.get("perception", ()))
        if info.abort is not None:
            outcome, abort = "aborted", info.abort
            break
        if info.done:
            outcome = "success" if info.success else "premature_end"
            break
    episode = {
        "success": outcome == "success",
        "outcome": outcome,
        "abort": abort,
        "steps": steps,
        "injected": {kind.label: events[kind] for kind in INJECTED_FAILURES},
        "disturbances": disturbances,
        "invalid": events[Event.INVALID],
        "physical_failures": events[Event.PHYSICAL_FAILURE],
        "first_deviation": shadow.first_deviation,
        "wall_s": time.perf_counter() - t_episode,
        "latencies_ns": latencies,
    }
    if not task.is_swap:  # how big the episode's task was, and how many moves it took over the fewest
        perm = [start.starts.index(goal) for goal in start.goals]
        episode.update(n_cubes=start.n, cycle_type=list(cycle_type(perm)), min_moves=min_moves(perm), moves=int(places))
    if primitive_wall:
        episode.update(primitive_wall_s=primitive_wall, sim_s=sim_s)
    if perception:  # the arm's camera observer: one record per observation the planner was given or refused
        episode.update(
            perception=perception,
            perception_errors=sum(r["error"] for r in perception),
            reobservations=sum(r["looks"] - 1 for r in perception),
        )
    return episode


def rollout_batch(
    policy: BatchPolicy,
    episodes: int,
    failures: FailureModel,
    grid_size: int = 10,
    max_steps: int = 100,
    seed: int = 0,
    task: TaskSpec | None = None,
) -> dict[str, np.ndarray | float]:
    """Run ``policy`` in ``episodes`` grid episodes of ``task`` (None: the swap) at once until each says End or
    uses ``max_steps``.

    The policy sees observations [N, F + 1]: the task's `ObsLayout` (the swap's `world.OBS_FIELDS`) and the code of
    the executor's last report.

    The world and the network step all N episodes together (`src.task.batch_world`): one matrix product per
    layer per step instead of N matvecs. The episodes are drawn from ``np.random.default_rng(seed)`` as a
    batch, so they are not those of `rollout_episode` for the same seed: the two agree in distribution, not
    episode by episode. Returns per-episode arrays [N]: success (bool), outcome (index into `OUTCOMES`), steps,
    one count per injected failure kind (pick_slip, misplace, carry_drop), invalid, disturbances, and where the
    policy first left the expert's path in the true state (as `ExpertShadow`): deviation_step (-1: never) and
    deviation_after (an index into `CONTEXTS`); wall_s, the seconds the loop took; and for a permute task
    n_cubes, cycle_type (each episode's, as text: "3+2"), min_moves and moves (Place decisions).
    """
    task = task or TaskSpec()
    layout = layout_of(task)
    rng = np.random.default_rng(seed)
    s = bw.sample_initial_states(task, episodes, grid_size, rng)
    start = s
    counted = ("steps", *(kind.label for kind in INJECTED_FAILURES), "invalid", "disturbances")
    out = {k: np.zeros(episodes, dtype=np.int64) for k in counted}
    out["deviation_step"] = np.full(episodes, -1)
    out["deviation_after"] = np.full(episodes, -1)
    last = np.full(episodes, CONTEXTS.index("start"))  # per live episode: what its last step did
    outcome = np.full(episodes, OUTCOMES.index("timeout"))
    live = np.arange(episodes)
    out["moves"] = np.zeros(episodes, dtype=np.int64)
    report = np.zeros(episodes, dtype=np.int64)  # the executor's report of the last action, as the envs send it
    t0 = time.perf_counter()
    policy.reset(episodes)
    for step in range(1, max_steps + 1):
        action, place = policy.act(np.concatenate([s.observation(layout), report[:, None]], axis=1))
        expert_action, expert_place = bw.expert_actions(s, task)
        departs = (action != expert_action) | (
            (expert_action == world.PLACE) & (place[:, 0] * grid_size + place[:, 1] != expert_place)
        )
        first = departs & (out["deviation_step"][live] < 0)
        out["deviation_step"][live[first]] = step - 1
        out["deviation_after"][live[first]] = last[first]
        u = rng.random((bw.step_draws(failures, s.slots), len(live)))
        s, event = bw.apply_actions(s, action, place, failures, u[0], u[1])
        report = report_codes(event, action)
        last = event
        out["steps"][live] = step
        out["moves"][live] += action == world.PLACE
        for kind in (*INJECTED_FAILURES, Event.INVALID):
            out[kind.label][live] += event == kind
        ended = action == world.END
        outcome[live[ended]] = np.where(
            s.is_solved()[ended], OUTCOMES.index("success"), OUTCOMES.index("premature_end")
        )
        go = ~ended
        if not go.any():
            break
        s, live, report, last = s.take(go), live[go], report[go], last[go]
        policy.keep(go)
        s, moved = bw.disturb(s, failures, u[2:, go])
        out["disturbances"][live] += moved
        last = np.where(moved, CONTEXTS.index("disturbance"), last)
    wall = time.perf_counter() - t0
    result = {**out, "outcome": outcome, "success": outcome == OUTCOMES.index("success"), "wall_s": wall}
    if task.is_swap:
        del result["moves"]
    else:
        result.update(episode_tasks(start))
    return result


def episode_tasks(s: bw.BatchState) -> dict[str, np.ndarray]:
    """Per episode of a batch at its start: n_cubes, cycle_type (as text, "3+2"; "" for none), min_moves."""
    perms = [[row.starts.index(g) for g in row.goals] for row in (s.row(i) for i in range(len(s)))]
    return {
        "n_cubes": s.n.copy(),
        "cycle_type": np.array(["+".join(str(c) for c in cycle_type(p)) for p in perms]),
        "min_moves": np.array([min_moves(p) for p in perms], dtype=np.int64),
    }
