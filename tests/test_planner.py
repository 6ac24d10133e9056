"""The online planner contract, the grid world and the closed-loop success criterion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from src.data.encoding import ContinuousEncoder, DiscreteEncoder, with_reports, with_start_cells
from src.data.generator import run_expert_episode
from src.envs.grid import GridWorld
from src.evaluation.rollout import rollout_episode
from src.models.networks import RecurrentNet
from src.policies.checkpoint import CheckpointError
from src.policies.expert import ExpertPolicy
from src.policies.lstm import Planner
from src.task import world
from src.task.decision import Decision
from src.task.events import Event
from src.task.observation import REPORT_LABELS, observation_dict
from src.task.spec import TaskSpec
from src.task.world import FailureModel
from tests.helpers import REPO


def _obs_dicts(ep):
    """The episode's observations as env dicts, with the executor's report the generator's events imply."""
    obs = with_reports(ep.obs[None], ep.event[None], ep.action[None])[0]
    return [
        {
            "cube_a": (int(o[0]), int(o[1])),
            "cube_b": (int(o[2]), int(o[3])),
            "gripper_full": bool(o[4]),
            "temp": (int(o[5]), int(o[6])),
            "last_report": REPORT_LABELS[o[7]],
        }
        for o in obs
    ]


@pytest.mark.parametrize(
    "enc,cell",
    [
        (DiscreteEncoder(10), "lstm"),
        (ContinuousEncoder(10), "gru"),
        (DiscreteEncoder(10, failure_signal=True, start_cells=True), "lstm"),
        (ContinuousEncoder(10, start_cells=True), "lstm"),
    ],
    ids=["discrete-lstm", "continuous-gru", "discrete-report-start", "continuous-start"],
)
def test_step_by_step_equals_full_sequence(enc, cell):
    """The planner, fed one observation dict at a time, decides as the network over the sequence the datamodule
    builds (reports and start cells appended as it appends them)."""
    torch.manual_seed(0)
    net = RecurrentNet(enc.input_size, 10, cell=cell, hidden_size=16, num_layers=3)
    ep = run_expert_episode(10, np.random.default_rng(0), FailureModel(0.3, 0.3, 0.1))
    seq = ep.obs[None]
    if enc.failure_signal:
        seq = with_reports(seq, ep.event[None], ep.action[None])
    if enc.start_cells:
        seq = with_start_cells(seq)
    with torch.no_grad():
        a, x, y, _ = net(enc.encode(torch.from_numpy(seq.astype(np.int64))))
    planner = Planner(net, enc)
    planner.reset()
    for t, obs in enumerate(_obs_dicts(ep)):
        d = planner.act(obs)
        expected = int(a[0, t].argmax())
        assert d.action == world.ACTIONS[expected]
        if expected == world.PLACE:
            assert (d.x, d.y) == (int(x[0, t].argmax()), int(y[0, t].argmax()))
        else:
            assert d.x is None and d.y is None


def test_reset_clears_state(tiny_checkpoint):
    planner = Planner.from_checkpoint(tiny_checkpoint)
    ep = run_expert_episode(10, np.random.default_rng(1), FailureModel(0.2, 0.2, 0.0))
    obs = _obs_dicts(ep)
    planner.reset()
    first = [planner.act(o) for o in obs]
    planner.reset()
    assert [planner.act(o) for o in obs] == first
    # reset() returns the state to zeros; acting moves it away from them.
    assert np.abs(np.concatenate([np.ravel(s) for s in planner.state])).sum() > 0
    planner.reset()
    assert np.abs(np.concatenate([np.ravel(s) for s in planner.state])).sum() == 0


BAD = [
    ({"cube_a": (10, 0)}, "cube_a"),
    ({"cube_b": (-1, 3)}, "cube_b"),
    ({"cube_b": (3, 4)}, "one cell"),
    ({"temp": (1.5, 2)}, "temp"),
    ({"gripper_full": "yes"}, "gripper_full"),
    ({"cube_a": (1, 2, 3)}, "cube_a"),
    ({"extra": 1}, "unknown keys"),
]


@pytest.mark.parametrize("change,message", BAD)
def test_bad_observation_raises_and_leaves_state_untouched(tiny_checkpoint, change, message):
    planner = Planner.from_checkpoint(tiny_checkpoint)
    good = {"cube_a": (3, 4), "cube_b": (7, 1), "gripper_full": False, "temp": (0, 9)}
    planner.reset()
    planner.act(good)
    before = np.concatenate([np.ravel(s) for s in planner.state]).copy()
    with pytest.raises(ValueError, match=message):
        planner.act({**good, **change})
    assert np.array_equal(before, np.concatenate([np.ravel(s) for s in planner.state]))
    missing = dict(good)
    del missing["temp"]
    with pytest.raises(ValueError, match="missing"):
        planner.act(missing)


def test_checkpoint_errors_are_clear(tiny_checkpoint, tmp_path):
    truncated = tmp_path / "trunc.ckpt"
    truncated.write_bytes(tiny_checkpoint.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="could not be read"):
        Planner.from_checkpoint(truncated)
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}, "something": 1}, foreign)
    with pytest.raises(CheckpointError, match="not a planner checkpoint"):
        Planner.from_checkpoint(foreign)
    with pytest.raises(CheckpointError, match="encoding='discrete'"):
        Planner.from_checkpoint(tiny_checkpoint, encoding="continuous")
    with pytest.raises(CheckpointError, match="does not exist"):
        Planner.from_checkpoint(tmp_path / "nope.ckpt")


@pytest.mark.slow
def test_a_checkpoint_of_a_newer_format_is_refused_with_one_line(tiny_checkpoint, tmp_path):
    """evaluate.py names the file and the formats it reads, exit 2; loading the spec needs no Lightning."""
    import subprocess
    import sys

    from src.models.spec import CHECKPOINT_FORMAT, SPEC_KEY

    ckpt = torch.load(tiny_checkpoint, map_location="cpu", weights_only=True)
    assert ckpt[SPEC_KEY]["format"] == 1, "a swap checkpoint keeps the first format"
    ckpt[SPEC_KEY]["format"] = CHECKPOINT_FORMAT + 1
    newer = tmp_path / "newer.ckpt"
    torch.save(ckpt, newer)
    with pytest.raises(CheckpointError, match=f"checkpoint format {CHECKPOINT_FORMAT + 1}, newer"):
        Planner.from_checkpoint(newer)
    proc = subprocess.run(
        [sys.executable, "evaluate.py", f"checkpoint={newer}", "eval.episodes=2", f"hydra.run.dir={tmp_path}/o",
         f"paths.mlruns_dir={tmp_path}/mlruns"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "newer than this code reads" in lines[0], proc.stderr[-2000:]
    # The policy's spec module loads without Lightning (a served or evaluated policy never needs the trainer).
    code = "import sys, src.policies.checkpoint; print('lightning' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr[-2000:]


@pytest.mark.parametrize("disturb_p", [0.0, 0.15])
def test_grid_world_driven_by_expert_reproduces_generator_episodes(disturb_p):
    failures = FailureModel(0.25, 0.25, disturb_p)
    for seed in range(30):
        ep = run_expert_episode(10, np.random.default_rng(seed), failures)
        env = GridWorld(10, failures)
        expert = ExpertPolicy(10)
        obs = env.reset(seed=seed)
        seen = [obs]
        expert.reset()
        while True:
            d = expert.act(obs)
            obs, info = env.step(d)
            if info.done:
                break
            seen.append(obs)
        assert seen == _obs_dicts(ep)
        assert info.success
        # The executor reports exactly the injected failures of the previous step.
        reports = [o["last_report"] for o in seen[1:]]
        assert reports.count("pick_slip") == int((ep.event[:-1] == Event.PICK_SLIP).sum())
        assert reports.count("misplace") == int((ep.event[:-1] == Event.MISPLACE).sum())


def test_success_rejects_end_before_the_swap():
    class EndsEarly:
        def __init__(self):
            self.expert = ExpertPolicy(10)
            self.t = 0

        def reset(self):
            self.expert.reset()
            self.t = 0

        def act(self, obs):
            self.t += 1
            return Decision("End") if self.t == 5 else self.expert.act(obs)

    env = GridWorld(10, FailureModel(0.0, 0.0, 0.0))
    ep = rollout_episode(EndsEarly(), env, max_steps=100, seed=3)
    assert not ep["success"] and ep["outcome"] == "premature_end" and ep["steps"] == 5
    ok = rollout_episode(ExpertPolicy(10), env, max_steps=100, seed=3)
    assert ok["success"] and ok["steps"] == 7

    # A planner that never says End fails by timeout exactly at the budget.
    class NeverEnds(EndsEarly):
        def act(self, obs):
            d = self.expert.act(obs)
            return Decision("PickA") if d.action == "End" else d

    late = rollout_episode(NeverEnds(), env, max_steps=20, seed=3)
    assert late["outcome"] == "timeout" and late["steps"] == 20 and not late["success"]


def test_observation_dict_matches_world_observation():
    s = world.sample_initial_state(TaskSpec(), 10, np.random.default_rng(0))
    d = observation_dict(s)
    assert (*d["cube_a"], *d["cube_b"], int(d["gripper_full"]), *d["temp"]) == s.observation()
